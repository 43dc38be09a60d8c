"""Makes the source packages importable whether or not the venv has them installed."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for manifest in sorted((ROOT / "src").glob("*/package.xml")):
    path = str(manifest.parent)
    if path not in sys.path:
        sys.path.insert(0, path)


import pytest  # noqa: E402


@pytest.fixture
def start_node(monkeypatch):
    """graph_helpers.NodeStarter: node processes of the test, killed at its end if still running."""
    from graph_helpers import NodeStarter

    starter = NodeStarter(monkeypatch)
    yield starter
    starter.close()
