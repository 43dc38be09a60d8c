"""Switch off the shadow-map pass that pybullet's EGL renderer makes for every image, asked for or not.

``getCameraImage(..., shadow=0)`` only tells the shader to ignore the shadow map: the EGL plugin's
``GLInstancingRenderer::renderScene`` still draws the scene into its 4096x4096 shadow map first,
because it tests a file-level flag, ``static bool useShadowMap = true``, that no pybullet call
reaches in DIRECT mode (``configureDebugVisualizer`` goes to a GUI that is not there). On Mesa's
llvmpipe, the software rasteriser of a machine without a GPU, clearing that map is a 16-bit fill of
32 MiB: 8-12 ms of every render, 1.6 against 13.6 ms for a 64x48 image and 19 against 28 ms for
MARCO's 768x576 (bench/bench_sim_camera.py). Without the pass the renderer takes its plain shader
path, which is what ``shadow=0`` promises.

The flag is a local symbol, so it is found in the plugin file's ELF symbol table, and written only if
everything checks: a 64-bit little-endian shared object mapped once from offset 0, a one-byte data
object of that name inside a writable mapping of the file, holding true. Anything else (a stripped
or rebuilt plugin, another layout) leaves the renderer as it is and says why: images stay right, only
slower.
"""
from __future__ import annotations

import ctypes
import os
import struct

SYMBOL = b"useShadowMap"
_SHT_SYMTAB, _STT_OBJECT, _PT_LOAD = 2, 1, 1


def _symbol_offset(path: str, name: bytes) -> tuple[int, int]:
    """(st_value, st_size) of the data object ``name`` in the ELF64 file's .symtab; ValueError if absent."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError("not a 64-bit little-endian ELF file")
    e_phoff, e_shoff = struct.unpack_from("<QQ", data, 0x20)
    e_phentsize, e_phnum, e_shentsize, e_shnum = struct.unpack_from("<HHHH", data, 0x36)
    first_load = next((struct.unpack_from("<IIQQ", data, e_phoff + i * e_phentsize)
                       for i in range(e_phnum)
                       if struct.unpack_from("<I", data, e_phoff + i * e_phentsize)[0] == _PT_LOAD), None)
    if first_load is None or first_load[2] != 0 or first_load[3] != 0:
        raise ValueError("its first loadable segment does not start at offset and address 0")
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, e_shoff + i * e_shentsize) for i in range(e_shnum)]
    for sh in sections:
        if sh[1] != _SHT_SYMTAB:
            continue
        strtab = sections[sh[6]]
        strings = data[strtab[4]:strtab[4] + strtab[5]]
        for k in range(sh[5] // 24):
            st_name, st_info, _, _, st_value, st_size = struct.unpack_from("<IBBHQQ", data, sh[4] + 24 * k)
            if st_info & 0xF == _STT_OBJECT and strings[st_name:st_name + len(name) + 1] == name + b"\0":
                return st_value, st_size
        raise ValueError(f"no data object {name.decode()} in its symbol table")
    raise ValueError("it has no symbol table (stripped)")


def _mappings(path: str) -> list[tuple[int, int, str, int]]:
    """(start, end, permissions, file offset) of this process's mappings of ``path``."""
    real = os.path.realpath(path)
    rows = []
    with open("/proc/self/maps") as maps:
        for line in maps:
            fields = line.split(maxsplit=5)
            if len(fields) == 6 and fields[5].strip() == real:
                start, end = (int(x, 16) for x in fields[0].split("-"))
                rows.append((start, end, fields[1], int(fields[2], 16)))
    return rows


def shadow_map_flag(plugin_path: str) -> ctypes.c_uint8:
    """The loaded EGL plugin's ``useShadowMap``, as a byte to read or write; ValueError says why not."""
    try:
        value, size = _symbol_offset(plugin_path, SYMBOL)
    except (OSError, struct.error, IndexError) as exc:
        raise ValueError(f"{plugin_path}: {exc}") from exc
    if size != 1:
        raise ValueError(f"{SYMBOL.decode()} is {size} bytes, not a bool")
    maps = _mappings(plugin_path)
    bases = [start for start, _, _, offset in maps if offset == 0]
    if len(bases) != 1:
        raise ValueError(f"the plugin is mapped {len(bases)} times from offset 0, not once (not loaded?)")
    address = bases[0] + value
    if not any(start <= address < end and "w" in perms for start, end, perms, _ in maps):
        raise ValueError(f"{SYMBOL.decode()} is not in a writable mapping of the plugin")
    flag = ctypes.c_uint8.from_address(address)
    if flag.value not in (0, 1):
        raise ValueError(f"{SYMBOL.decode()} holds {flag.value}, not a bool: the layout is not the one expected")
    return flag


def disable_shadow_pass(plugin_path: str) -> str | None:
    """Clear the loaded EGL plugin's ``useShadowMap``; None when done, else why it was left alone."""
    try:
        shadow_map_flag(plugin_path).value = 0
    except ValueError as exc:
        return str(exc)
    return None
