"""The embedded runtime's message classes, generated from the ROS 2 Jazzy definitions.

The classes are built on first use from the Jazzy message definitions that the ``rosbags`` library
maintains (never typed in by hand), as Cyclone DDS ``IdlStruct`` types named exactly as
rmw_cyclonedds names them (``sensor_msgs::msg::dds_::Image_``), keyless and final, so they
serialise as classic CDR (XCDR1) byte-identical to a ROS 2 peer. ``uint8[]``/``byte[]`` fields are
Python ``bytes``: same wire layout as ``sequence<uint8>``, about 20x faster to serialise.

This module hands out these classes whichever runtime is in force, because the embedded ``Node``
accepts no others: the runtime itself and the tests of its internals take them from here even in
a process where ``vs_runtime.interfaces`` gives rclpy's. ``from vs_runtime.embedded.messages import
Image`` works for every name of ``vs_runtime.interfaces.MESSAGES``.
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache
from typing import Any

from vs_runtime.interfaces import MESSAGES, dds_type_name, full_type_name, typestore


def get_message(type_name: str) -> type:
    """Generated class for ``pkg/msg/Name`` (``pkg/Name`` accepted too): one class per type, always."""
    return _dds_type(full_type_name(type_name))


@lru_cache(maxsize=None)
def _dds_type(full_name: str) -> type:
    from cyclonedds.idl import make_idl_struct
    from cyclonedds.idl import types as t

    from vs_runtime import _cyclone_bytes  # noqa: F401  (teaches Cyclone's type builder about bytes)

    store = typestore()
    if full_name not in store.fielddefs:
        raise ValueError(f"unknown message type {full_name!r}: not in the ROS 2 Jazzy definitions")
    consts, fields = store.fielddefs[full_name]

    base_types = {
        "bool": bool, "byte": t.uint8, "char": t.uint8,
        "int8": t.int8, "uint8": t.uint8, "int16": t.int16, "uint16": t.uint16,
        "int32": t.int32, "uint32": t.uint32, "int64": t.int64, "uint64": t.uint64,
        "float32": t.float32, "float64": t.float64,
    }
    base_defaults = {"bool": False, "float32": 0.0, "float64": 0.0, "string": ""}

    def resolve(desc) -> tuple[Any, Any]:
        """(annotation, default factory) of one field descriptor."""
        kind, arg = desc
        kind = int(kind)
        if kind == 1:  # BASE
            name, bound = arg
            default = base_defaults.get(name, 0)
            if name == "string":
                return (t.bounded_str[bound] if bound else str), (lambda: "")
            if name not in base_types:
                raise ValueError(f"{full_name}: field type {name} is not supported")
            return base_types[name], (lambda d=default: d)
        if kind == 2:  # NAME
            sub = _dds_type(arg)
            return sub, sub
        inner_desc, length = arg
        if int(inner_desc[0]) == 1 and inner_desc[1][0] in ("uint8", "byte", "char") and kind == 4 and not length:
            return bytes, bytes
        inner, inner_factory = resolve(inner_desc)
        if kind == 3:  # ARRAY
            return t.array[inner, length], (lambda f=inner_factory, n=length: [f() for _ in range(n)])
        if kind == 4:  # SEQUENCE
            return (t.sequence[inner, length] if length else t.sequence[inner]), list
        raise ValueError(f"{full_name}: unsupported field kind {desc!r}")

    annotations = {}
    factories = {}
    for fname, desc in fields:
        annotations[fname], factories[fname] = resolve(desc)

    pkg, _, name = full_name.split("/")
    cls = make_idl_struct(name, dds_type_name(full_name), annotations, dataclassify=False)
    for fname in annotations:
        setattr(cls, fname, dataclasses.field(default_factory=factories[fname]))
    cls = dataclasses.dataclass(cls)
    cls.__ros_type__ = full_name
    cls.__module__ = f"{pkg}.msg"
    for cname, _ctype, value in consts:
        setattr(cls, cname, value)
    return cls


def __getattr__(name: str) -> type:
    if name in MESSAGES:
        cls = get_message(MESSAGES[name])
        globals()[name] = cls
        return cls
    raise AttributeError(f"module 'vs_runtime.embedded.messages' has no message {name!r}")
