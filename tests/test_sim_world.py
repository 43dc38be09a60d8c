"""SimWorld's renderer: the EGL plugin's shadow-map pass is off, and nothing is written where it should not be."""
from __future__ import annotations

import ctypes
import pkgutil
import shutil
import subprocess

import numpy as np
import pytest

from vs_sim import egl_shadow_pass
from vs_sim.world import SimWorld


@pytest.fixture
def egl_world():
    """A world of its own per test: after one EGL client is closed, another in the process renders black."""
    world = SimWorld(0.01, "auto")
    if world.renderer != "egl":
        world.close()
        pytest.skip("the EGL renderer plugin does not load on this machine")
    yield world
    world.close()


def test_the_egl_plugins_shadow_pass_is_switched_off(egl_world):
    assert egl_world.shadow_pass_kept is None
    plugin = pkgutil.get_loader("eglRenderer").get_filename()
    value, size = egl_shadow_pass._symbol_offset(plugin, egl_shadow_pass.SYMBOL)
    base = next(start for start, _, _, offset in egl_shadow_pass._mappings(plugin) if offset == 0)
    assert size == 1 and ctypes.c_uint8.from_address(base + value).value == 0
    assert egl_shadow_pass.shadow_map_flag(plugin).value == 0
    # once done in a process, a second call finds it done
    assert egl_shadow_pass.disable_shadow_pass(plugin) is None


def test_without_the_pass_a_render_still_obeys_the_camera(egl_world):
    """A black square in front of a white wall, rendered without the pass: its corners where K puts them."""
    import pybullet as pb

    from vs_common.camera_model import PinholeCamera
    from vs_common.transforms import look_at

    camera = PinholeCamera(320, 240, 300.0, 300.0, 159.5, 119.5)
    egl_world.add_visual(pb.GEOM_BOX, (2.0, 0.0, 1.0), halfExtents=[0.005, 1.5, 1.5], rgba=(1, 1, 1, 1))
    egl_world.add_visual(pb.GEOM_BOX, (1.99, 0.0, 1.0), halfExtents=[0.001, 0.2, 0.2], rgba=(0, 0, 0, 1))
    rgb = egl_world.render(camera, look_at((0.0, 0.0, 1.0), (2.0, 0.0, 1.0)))
    dark = rgb.mean(axis=2) < 128
    rows, cols = np.nonzero(dark)
    # the square's half side 0.2 m at 1.99 m: 300 * 0.2 / 1.99 = 30.2 px about the principal point
    half = 300.0 * 0.2 / 1.99
    assert abs(cols.mean() - 159.5) < 0.5 and abs(rows.mean() - 119.5) < 0.5
    assert abs((cols.max() - cols.min() + 1) / 2 - half) < 1.0 and abs((rows.max() - rows.min() + 1) / 2 - half) < 1.0


def test_a_file_that_is_not_the_loaded_plugin_is_left_alone(tmp_path):
    not_elf = tmp_path / "plugin.so"
    not_elf.write_bytes(b"\x7fELF" + bytes(60))
    assert "64-bit little-endian" in egl_shadow_pass.disable_shadow_pass(str(not_elf))
    truncated = tmp_path / "truncated.so"
    truncated.write_bytes(b"\x7fELF\x02\x01" + bytes(20))
    assert egl_shadow_pass.disable_shadow_pass(str(truncated)) is not None
    assert "No such file" in egl_shadow_pass.disable_shadow_pass(str(tmp_path / "absent.so"))

    plugin = pkgutil.get_loader("eglRenderer")
    if plugin is None:
        pytest.skip("no EGL renderer plugin to copy")
    copy = tmp_path / "copy.so"
    shutil.copy(plugin.get_filename(), copy)
    # the right symbol in a file this process has not loaded: nowhere to write
    assert "mapped 0 times" in egl_shadow_pass.disable_shadow_pass(str(copy))
    if shutil.which("strip"):
        subprocess.run(["strip", "--strip-all", str(copy)], check=True)
        assert "stripped" in egl_shadow_pass.disable_shadow_pass(str(copy))
