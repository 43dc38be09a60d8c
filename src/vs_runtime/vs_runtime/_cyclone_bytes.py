"""Teaches cyclonedds 11.0.1's XTypes builder that a ``bytes`` field is ``sequence<uint8>``.

Its serialiser already writes ``bytes`` exactly as ``sequence<uint8>`` (uint32 length, raw octets),
and 20x faster than a Python list of ints, but creating a Topic fails with "Cannot construct
typeobject for entity <class 'bytes'>" because the type-object builder has no case for it.
Mapping ``bytes`` to ``sequence[uint8]`` there gives the type object that the wire layout already
has, so our own readers and writers match each other and ROS 2 peers alike. Imported for its effect.
"""
from typing import get_args

from cyclonedds.idl import _xt_builder
from cyclonedds.idl import types as _t

_SEQ_U8 = get_args(_t.sequence[_t.uint8])[1]  # the builder sees the metadata object, not the Annotated
_builder = _xt_builder.XTBuilder

if not getattr(_builder, "_vs_bytes_patched", False):
    _orig_identifier = _builder._xt_type_identifier.__func__
    _orig_plain = _builder._impl_xt_is_plain.__func__
    _orig_descriptive = _builder._impl_xt_is_fully_descriptive.__func__

    def _xt_type_identifier(cls, name, entity, minimal):
        return _orig_identifier(cls, name, _SEQ_U8 if entity is bytes else entity, minimal)

    def _impl_xt_is_plain(cls, _type):
        return _orig_plain(cls, _SEQ_U8 if _type is bytes else _type)

    def _impl_xt_is_fully_descriptive(cls, _type):
        return _orig_descriptive(cls, _SEQ_U8 if _type is bytes else _type)

    _builder._xt_type_identifier = classmethod(_xt_type_identifier)
    _builder._impl_xt_is_plain = classmethod(_impl_xt_is_plain)
    _builder._impl_xt_is_fully_descriptive = classmethod(_impl_xt_is_fully_descriptive)
    _builder._vs_bytes_patched = True
