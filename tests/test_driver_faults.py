"""Clock and restart faults of the three drivers (issue 7): what each must do when /clock misbehaves or it crashes.

Every driver runs as a process on its sim backend with ``use_sim_time:=true``; the test process is its
simulator (it publishes /clock, plays the robot behind sim/*) and its controller (valid commands at
50 Hz). See tests/fault_helpers.py. One driver process serves all the cases of its driver, in order.

Clock faults, for the velocity drivers (pioneer_driver, arm_driver), whose watchdog runs in the
driver's ROS clock (simulated time):

* /clock jumps back 100 s as the commands stop: the output is zero within ``watchdog_timeout`` of
  the driver's clock after the jump (``now - last > timeout`` alone would wait 100 s), and commands
  stamped in the old timeline, sent after the jump, move nothing.
* /clock jumps forward 5 s (more than the watchdog) as the commands stop: zero at once, and commands
  stamped before the jump move nothing.
* /clock stops (no more ticks) while the commands keep their stamps, then resumes. A stopped
  simulated clock is a frozen simulation (paused, or a lockstep simulator waiting for its graph):
  the robot, which lives in that simulator, does not move however long the freeze lasts, so there
  is nothing to stop, and a driver that stopped on wall time would stop the robot at every lockstep
  wait. What is asserted: during a freeze of 3x the watchdog in wall time the driver goes on
  answering the commands, which are current in simulated time, as they ask; once the clock runs
  again and the same stamps age, it stops within the watchdog of simulated time (``max_command_age``
  refuses them), so the robot moves on them no longer than that in its own time.
* /clock restarts from 0 (a restarted simulator) while the controller goes on in the old timeline:
  zero within the watchdog, nothing moves on those commands, and fresh ones in the new timeline move it.

For the NXC-100 driver, which has no watchdog (it sends one point-to-point move at a time to a
controller that finishes it), the clock faults are about which goals it moves to: none stamped in
another timeline, whether they arrive after the fault or wait in its queue; its move time-out runs
in simulated time; and it takes fresh goals again after the clock went back.

Restart faults, every driver: SIGKILL while commands stream and the robot moves, then a new process.
Under a latched e-stop: not one moving command until the release, then motion on fresh commands;
twice, with ``true`` published while no driver ran, and with the latched publisher's value held back
for a second after the restart (a driver that does not wait for it moves then, every time, where the
plain restart catches it only when DDS delivers the value late). With ``e_stop`` latched false:
motion only on fresh commands (the controller's pre-crash commands are replayed, alone and then mixed
into the stream, and must move nothing). For the NXC-100 "moving" means a move sent to its arm (a
joint target other than where the arm is).

The velocity drivers run on both runtimes (rclpy, and VS_RUNTIME=dds), the NXC-100 on rclpy. Each
fault's time to a stop is printed (``-s``), and tabled at the end of the module: in wall time, and
in simulated time as the test's clock read when the stop arrived, which bounds the driver's own
clock at the stop from above. Defects found are strict xfails naming file and cause (``KNOWN`` for
one runtime's).
"""
from __future__ import annotations

import functools
import time

import pytest

from fault_helpers import S, ArmRig, Nxc100Rig, PioneerRig
from graph_helpers import join_domain, leave_domain, private_env

STOPS: dict[tuple[str, str], tuple[float, float]] = {}  # (driver, fault) -> (wall s, sim s) to a stop
JUMP_BACK_S = 100.0
JUMP_FORWARD_S = 5.0
WALL_SLACK_S = 3.0  # wall time a stop may take beyond its bound on a loaded 2-core machine: a deadline, not a measure


# Cases a runtime fails, by (test, runtime): strict xfail, so that the fix shows as XPASS. Each names the defect.
KNOWN: dict[tuple[str, str], str] = {}


@pytest.fixture(autouse=True)
def known_failure(request):
    rig = next((request.getfixturevalue(n) for n in ("velocity", "nxc100") if n in request.fixturenames), None)
    reason = KNOWN.get((request.function.__name__, getattr(rig, "runtime", None)))
    if reason:
        request.applymarker(pytest.mark.xfail(strict=True, reason=reason))


def recovering(test):
    """A case that fails leaves its driver process replaced, so that the next case starts from a sane driver."""
    @functools.wraps(test)
    def run(**fixtures):
        rig = fixtures.get("velocity") or fixtures.get("nxc100")
        try:
            return test(**fixtures)
        except BaseException:
            rig.recover()
            raise
    return run


@pytest.fixture(scope="module", autouse=True)
def table():
    yield
    if STOPS:
        print("\n\ntime to a stop after each fault (wall s / driver clock s)")
        for (driver, fault), (wall, sim) in sorted(STOPS.items()):
            print(f"  {driver:22s} {fault:28s} {wall:6.3f} / {sim:6.3f}")


_OPEN: list = []  # the one rig alive: each has its own domain and /clock, and rclpy one context per process


def _close_open_rig() -> None:
    from vs_runtime.ros import try_shutdown

    while _OPEN:
        rig, saved = _OPEN.pop()
        rig.close()
        try_shutdown()
        leave_domain(saved)


def _rig(kind, runtime: str):
    """A rig with its driver started in a private domain the test process joins; closed at the end.

    pytest keeps a parametrized module fixture until another parameter or the module's end needs it
    gone; the next rig closes the one before, so that only one driver and one /clock run at a time.
    """
    from vs_runtime.ros import init

    _close_open_rig()
    env = private_env()
    saved = join_domain(env)
    init(args=[])
    rig = kind(env, runtime)
    _OPEN.append((rig, saved))
    try:
        rig.start()
        yield rig
    finally:
        if _OPEN and _OPEN[-1][0] is rig:
            _close_open_rig()


@pytest.fixture(scope="module", params=[(PioneerRig, "rclpy"), (ArmRig, "rclpy"), (PioneerRig, "dds"), (ArmRig, "dds")],
                ids=["pioneer_driver", "arm_driver", "pioneer_driver-dds", "arm_driver-dds"])
def velocity(request):
    yield from _rig(*request.param)


@pytest.fixture(scope="module")
def nxc100():
    yield from _rig(Nxc100Rig, "rclpy")


def record(rig, fault: str, stop) -> None:
    name = f"{rig.executable}[{rig.runtime}]"
    STOPS[(name, fault)] = (stop.wall_s, stop.sim_s)
    print(f"{name} {fault}: stopped {stop.wall_s:.3f} s (wall), {stop.sim_s:.3f} s (driver clock) after it")


# --------------------------------------------------------------------------- velocity drivers: clock


def _jump_with_commands_stopping(rig, delta_s: float, fault: str) -> None:
    rig.drive()
    rig.quiesce()  # no command in flight: the stop below is the watchdog's, not an answer to a late command
    before = rig.clock.now_ns
    n, wall0 = len(rig.sent), time.monotonic()
    rig.clock.jump_to(before + int(delta_s * S))
    jumped = rig.clock.now_ns
    stop = rig.time_to_rest(n, wall0, jumped, rig.watchdog_s + WALL_SLACK_S,
                            f"{fault}: the output is zero")
    record(rig, fault, stop)
    assert stop.sim_s <= rig.sim_bound_s, f"{fault}: stopped {stop.sim_s:.3f} s of the driver's clock after it"
    # a controller that has not seen the jump goes on in the old timeline: nothing moves on that
    n = len(rig.sent)
    rig.stamp_ns = lambda: before + (rig.clock.now_ns - jumped)
    rig.streaming = True
    rig.run_for(0.5, f"{fault}: commands stamped in the old timeline", invariant=lambda: not rig.moving_since(n))
    assert len(rig.sent) >= n + 10, "the driver answers them (with stops), it is not deaf"
    rig.drive(f"{fault}: fresh commands in the new timeline move the robot again")


@recovering
def test_clock_jump_back_stops_within_the_watchdog(velocity):
    _jump_with_commands_stopping(velocity, -JUMP_BACK_S, f"/clock back {JUMP_BACK_S:g} s")


@recovering
def test_clock_jump_forward_beyond_the_watchdog_stops(velocity):
    _jump_with_commands_stopping(velocity, JUMP_FORWARD_S, f"/clock forward {JUMP_FORWARD_S:g} s")


@recovering
def test_a_stopped_clock_freezes_the_driver_with_the_simulation(velocity):
    rig = velocity
    rig.drive()
    frozen = rig.clock.now_ns
    rig.clock.running = False  # no more /clock
    rig.stamp_ns = lambda: frozen  # the controller's clock is frozen too: its commands keep the stamp
    n = len(rig.sent)
    rig.run_for(3 * rig.watchdog_s, "a frozen simulation: the driver answers the commands as they ask",
                invariant=lambda: all(rig.moves(s) for s in rig.sent[n:]))
    assert len(rig.sent) >= n + 20, "the commands are answered during the freeze"
    # simulated time runs again; the same stamps now age in it
    n, wall0 = len(rig.sent), time.monotonic()
    rig.clock.running = True
    stop = rig.time_to_rest(n, wall0, frozen, rig.watchdog_s + WALL_SLACK_S,
                            "once the clock runs again the frozen stamps go stale: the output is zero")
    record(rig, "/clock stops, then resumes", stop)
    assert stop.sim_s <= rig.sim_bound_s
    n = len(rig.sent)
    rig.run_for(0.3, "the stale commands move nothing", invariant=lambda: not rig.moving_since(n))
    rig.drive()


@recovering
def test_the_pioneer_driver_stamps_its_state_when_measured_never_ahead_of_its_clock(velocity):
    """A controller brings the reported rates forward to now by their age: odom stamped with the driver's
    tick rather than the measurement said they were younger than they were (marco_kinematics.current_rates)."""
    rig = velocity
    if not isinstance(rig, PioneerRig):
        pytest.skip("pioneer_driver's sim backend stamps its state; arm_driver's reports are its tick's")
    rig.drive()
    try:
        rig.state_offset_ns = -int(0.04 * S)  # each state measured 40 ms before it goes out
        n = len(rig.states)
        rig.run_for(0.5, "states measured 40 ms before they go out")
        echoed = {stamp for stamp, _ in rig.states[n:]}
        assert len(echoed) >= 5 and echoed <= set(rig.state_stamps), (
            f"odom stamps {sorted(echoed)[:5]} are not the measurements' {rig.state_stamps[-5:]}")
        rig.state_offset_ns = int(1.0 * S)  # a state stamped ahead of /clock
        n = len(rig.states)
        rig.run_for(0.5, "states stamped 1 s ahead of /clock")
        ahead = [stamp for stamp, _ in rig.states[n:] if stamp > rig.clock.now_ns]
        assert len(rig.states) >= n + 5 and not ahead, f"odom stamped ahead of /clock: {ahead[:3]}"
    finally:
        rig.state_offset_ns = 0


@recovering
def test_a_silent_simulator_has_its_robot_stopped_within_the_backend_timeout_of_wall_time(velocity):
    """A simulator stopped (SIGSTOP) or dead: no /clock, no state. Simulated time stands still, so only the
    wall-time check of the backend can stop the robot; the controller still commands (as on a robot whose
    link died), and nothing moves until the simulator is back."""
    rig = velocity
    rig.drive()
    frozen = rig.clock.now_ns
    rig.clock.running, rig.clock.silent = False, True
    rig.stamp_ns = lambda: frozen
    n, wall0 = len(rig.sent), time.monotonic()
    # the driver's silence began with the simulator's last word, a little before this test's wall0
    last_word = max(rig.clock.published_wall, rig.state_wall)
    stop = rig.time_to_rest(n, wall0, frozen, rig.backend_s + rig.tick_s + WALL_SLACK_S,
                            "a silent simulator: the output is zero")
    record(rig, "simulator silent (no /clock)", stop)
    quiet = stop.wall_s + (wall0 - last_word)
    assert quiet >= rig.backend_s, f"held {quiet:.3f} s after the simulator's last word, before backend_timeout " \
                                   f"{rig.backend_s} s"
    n = len(rig.sent)
    rig.run_for(0.5, "silent: the commands are answered with zeros", invariant=lambda: not rig.moving_since(n))
    assert len(rig.sent) >= n + 10, "the driver answers the commands (with stops), it is not deaf"
    rig.clock.running, rig.clock.silent = True, False
    rig.drive("the simulator is back: fresh commands move the robot again")


@recovering
def test_a_restarted_simulator_clock_never_moves_on_the_old_timeline(velocity):
    rig = velocity
    rig.drive()
    before = rig.clock.now_ns
    n, wall0 = len(rig.sent), time.monotonic()
    rig.clock.jump_to(0)
    # the controller has not seen the restart: it goes on stamping in the old timeline
    rig.stamp_ns = lambda: before + rig.clock.now_ns
    stop = rig.time_to_rest(n, wall0, 0, rig.watchdog_s + WALL_SLACK_S, "the restarted clock: the output is zero")
    record(rig, "/clock restarts from 0", stop)
    assert stop.sim_s <= rig.sim_bound_s
    n = len(rig.sent)
    rig.run_for(0.5, "commands of the old timeline move nothing", invariant=lambda: not rig.moving_since(n))
    rig.drive("fresh commands in the new timeline move the robot")


# --------------------------------------------------------------------------- restarts, every driver


def _restart_under_a_latched_e_stop(rig) -> None:
    """Not one motion from a restarted driver until the latched e-stop is released, then motion on fresh commands.

    Twice: with ``true`` published while no driver ran, and with a latched publisher whose value is
    still on its way (matched, nothing received yet: the window in which a driver that does not wait
    for it moves, stretched from the up to 0.37 s DDS takes to a full second).
    """
    rig.kill()
    rig.e_stop(True)  # the operator hits the e-stop while no driver runs
    k = rig.mark()
    rig.start()
    rig.until(lambda: "EMERGENCY STOP" in rig.log(), 10.0, "the new driver latches the e-stop",
              invariant=lambda: not rig.motions(k))
    rig.run_for(0.5, "held while fresh commands stream", invariant=lambda: not rig.motions(k))

    rig.kill()
    rig.silent_e_stop()
    k = rig.mark()
    rig.start()
    rig.run_for(1.0, "held while the latched e-stop's value is on its way", invariant=lambda: not rig.motions(k))
    rig.e_stop(True)
    rig.until(lambda: "EMERGENCY STOP" in rig.log(), 5.0, "the e-stop latches", invariant=lambda: not rig.motions(k))
    released = rig.clock.now_ns
    rig.e_stop(False)
    rig.until(lambda: len(rig.motions(k)) >= 2, 5.0, "released, it moves on fresh commands",
              invariant=lambda: all((rig.stamp_of(m) or 0) >= released - rig.max_age_s * S for m in rig.motions(k)))


def _restart_mid_stream(rig) -> None:
    """A driver restarted under a released e-stop moves on fresh commands only: the controller's
    pre-crash commands, replayed (a stuck sender: first alone, then mixed into the fresh stream),
    move nothing."""
    killed = rig.clock.now_ns
    replayed = killed - int((rig.max_age_s + 1.0) * S)
    rig.kill()
    if isinstance(rig, Nxc100Rig):
        rig.until(lambda: not rig.arm_moving(), 10.0, "the move under way ends (the cabinet finishes it)")
    k = rig.mark()
    rig.stamp_ns = lambda: replayed
    rig.start()
    rig.run_for(1.0, "the replayed commands alone move nothing", invariant=lambda: not rig.motions(k))
    count = [0]

    def mixed() -> int:
        count[0] += 1
        return rig.clock.now_ns if count[0] % 2 else replayed

    rig.stamp_ns = mixed
    rig.until(lambda: len(rig.motions(k)) >= 3, 10.0, "the new driver moves on the fresh commands among them",
              invariant=lambda: all((rig.stamp_of(m) or 0) > killed for m in rig.motions(k)))


@recovering
def test_a_driver_restarted_under_a_latched_e_stop_moves_only_after_the_release(velocity):
    velocity.drive()
    _restart_under_a_latched_e_stop(velocity)


@recovering
def test_a_driver_restarted_mid_stream_moves_only_on_fresh_commands(velocity):
    velocity.e_stop(False)
    velocity.drive()
    _restart_mid_stream(velocity)
    velocity.drive()


# --------------------------------------------------------------------------- the NXC-100 driver


def _old_timeline_moves(rig, m: int) -> list:
    """Moves after index ``m`` to goals stamped further ahead of the clock than max_goal_age when sent."""
    return [mv for mv in rig.moves[m:] if mv.goal_stamp_ns is not None
            and mv.goal_stamp_ns - mv.sim_ns > rig.max_age_s * S]


def _idle(rig) -> bool:
    return rig.status.get("message") == "idle" and rig.status.get("queue_length") == "0" and not rig.arm_moving()


@recovering
def test_nxc100_clock_jump_back_never_moves_to_goals_of_the_old_timeline(nxc100):
    rig = nxc100
    rig.drive()
    rig.until(lambda: int(rig.status.get("queue_length", "0")) >= 1 and rig.arm_moving(), 10.0,
              "goals wait in the queue while a move runs")
    rig.streaming = False
    before = rig.clock.now_ns
    m = len(rig.moves)
    rig.clock.jump_to(before - int(JUMP_BACK_S * S))
    jumped = rig.clock.now_ns
    rig.until(lambda: _idle(rig), 10.0, "the driver works off or drops its queue",
              invariant=lambda: not _old_timeline_moves(rig, m))
    rig.stamp_ns = lambda: before + (rig.clock.now_ns - jumped)  # a controller that has not seen the jump
    rig.streaming = True
    rig.run_for(0.5, "goals of the old timeline", invariant=lambda: not rig.moves[m:])


@recovering
def test_nxc100_restarted_simulator_clock_old_goals_refused_fresh_goals_moved(nxc100):
    rig = nxc100
    rig.drive()
    rig.streaming = False
    rig.until(lambda: _idle(rig), 10.0, "the driver is idle with an empty queue")
    before = rig.clock.now_ns
    m = len(rig.moves)
    rig.clock.jump_to(0)
    rig.stamp_ns = lambda: before + rig.clock.now_ns  # the controller goes on in the old timeline
    rig.streaming = True
    rig.run_for(0.5, "goals of the old timeline move nothing", invariant=lambda: not rig.moves[m:])
    rig.stamp_ns = lambda: rig.clock.now_ns
    rig.until(lambda: len(rig.moves) >= m + 2, 5.0, "fresh goals in the new timeline are moved to")


@recovering
def test_nxc100_clock_jump_forward_refuses_goals_from_before_it(nxc100):
    rig = nxc100
    rig.drive()
    rig.streaming = False
    rig.until(lambda: _idle(rig), 10.0, "the driver is idle with an empty queue")
    before = rig.clock.now_ns
    m = len(rig.moves)
    rig.clock.jump_to(before + int(JUMP_FORWARD_S * S))
    jumped = rig.clock.now_ns
    rig.stamp_ns = lambda: before + (rig.clock.now_ns - jumped)  # 5 s stale
    rig.streaming = True
    refused = int(rig.status["refused"])
    rig.run_for(0.5, "goals stamped before the jump move nothing", invariant=lambda: not rig.moves[m:])
    rig.until(lambda: int(rig.status["refused"]) >= refused + 5 and "s old" in rig.log(), 2.0,
              "the driver refuses them as stale")
    rig.drive()


@recovering
def test_nxc100_a_stopped_clock_freezes_the_move_without_a_time_out(nxc100):
    rig = nxc100
    rig.drive()
    rig.until(rig.arm_moving, 5.0, "a move runs")
    frozen = rig.clock.now_ns
    rig.clock.running = False
    rig.stamp_ns = lambda: frozen
    m = len(rig.moves)
    # longer than the sim backend's move time-out (3x the move + 2 s) in wall time
    rig.run_for(3.5, "frozen: no second move while one runs, no time-out",
                invariant=lambda: not rig.moves[m:] and "did not arrive in time" not in rig.log())
    rig.streaming = False
    rig.clock.running = True
    rig.until(lambda: _idle(rig), 10.0, "resumed: the move ends and the queue is worked off",
              invariant=lambda: "did not arrive in time" not in rig.log()
              and not rig.status.get("message", "").startswith("refused: backend"))
    rig.drive()


@recovering
def test_nxc100_restarted_under_a_latched_e_stop_moves_only_after_the_release(nxc100):
    nxc100.drive()
    _restart_under_a_latched_e_stop(nxc100)


@recovering
def test_nxc100_restarted_mid_stream_moves_only_to_fresh_goals(nxc100):
    nxc100.e_stop(False)
    nxc100.drive()
    _restart_mid_stream(nxc100)
