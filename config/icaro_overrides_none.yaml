# No overrides: the default of icaro_sim.launch.yaml's `overrides` argument. A file given there
# (overrides:=FILE) is loaded after config/icaro.yaml, the calibration and config/icaro_sim.yaml, and
# before each node's own launch values (control.law, torque_loop.host, ...), which it cannot change.
# rcl keeps each node pattern where it first appeared and applies the matching ones in that order
# (vs_runtime.rosargs.node_param_overrides): a key that config/icaro_sim.yaml sets under /**/sim
# (camera.latency, camera.noise_px, start.q, ...) is overridden only under /**/sim, and a key of the
# torque loop, which runs in the simulator, is surest there too. bench/bench_icaro_graph_findings.py
# writes such files, e.g.
#   /**/sim:
#     ros__parameters:
#       control.gravity_compensation: false
