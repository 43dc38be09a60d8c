"""Makes the source packages importable whether or not the venv has them installed."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for manifest in sorted((ROOT / "src").glob("*/package.xml")):
    path = str(manifest.parent)
    if path not in sys.path:
        sys.path.insert(0, path)


import pytest  # noqa: E402


WIDER_THAN_A_TEST = ("module", "package", "class")


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist with ``--dist loadgroup`` (make test), the tests of one module that share a fixture
    wider than one test form one group, which one worker runs, so the fixture is built once (the NXC-100
    calibration, a module's private domain); every other test is handed out on its own."""
    for item in items:
        fixtures = getattr(item, "_fixtureinfo", None)
        if fixtures and any(defs and defs[-1].scope in WIDER_THAN_A_TEST for defs in fixtures.name2fixturedefs.values()):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture(scope="session", autouse=True)
def _no_dead_fastdds_memory():
    """The suite kills nodes on purpose (SIGKILL leaves a Fast DDS participant's 16 MiB segment behind):
    what dead participants left is removed before and after it, or a few runs fill the machine's memory."""
    from vs_runtime.fastdds_shm import SHM_DIR, remove_zombies

    if SHM_DIR.is_dir():
        remove_zombies()
    yield
    if SHM_DIR.is_dir():
        remove_zombies()


@pytest.fixture
def start_node(monkeypatch):
    """graph_helpers.NodeStarter: node processes of the test, killed at its end if still running."""
    from graph_helpers import NodeStarter

    starter = NodeStarter(monkeypatch)
    yield starter
    starter.close()


@pytest.fixture(scope="module")
def joined_domain():
    """A private DDS domain for the module, which the test process joins (init) too; its env for node processes."""
    from graph_helpers import join_domain, leave_domain, private_env
    from vs_runtime.ros import init, try_shutdown

    env = private_env()
    saved = join_domain(env)
    init(args=[])
    yield env
    try_shutdown()
    leave_domain(saved)
