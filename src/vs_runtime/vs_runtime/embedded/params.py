"""Parameters with rclpy's types and rules: declared before use, typed by their default."""
from __future__ import annotations

from enum import IntEnum
from typing import Any


class ParameterNotDeclaredException(KeyError):
    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        return f"parameter {self.name!r} has not been declared"


class ParameterAlreadyDeclaredException(ValueError):
    pass


class InvalidParameterTypeException(TypeError):
    pass


class InvalidParameterValueException(ValueError):
    pass


class ParameterType(IntEnum):
    NOT_SET = 0
    BOOL = 1
    INTEGER = 2
    DOUBLE = 3
    STRING = 4
    BYTE_ARRAY = 5
    BOOL_ARRAY = 6
    INTEGER_ARRAY = 7
    DOUBLE_ARRAY = 8
    STRING_ARRAY = 9

    @classmethod
    def from_parameter_value(cls, value: Any) -> "ParameterType":
        if value is None:
            return cls.NOT_SET
        if isinstance(value, bool):
            return cls.BOOL
        if isinstance(value, int):
            return cls.INTEGER
        if isinstance(value, float):
            return cls.DOUBLE
        if isinstance(value, str):
            return cls.STRING
        if isinstance(value, (bytes, bytearray)):
            return cls.BYTE_ARRAY
        if isinstance(value, (list, tuple)):
            kinds = {cls.from_parameter_value(v) for v in value}
            if kinds == {cls.BOOL}:
                return cls.BOOL_ARRAY
            if kinds == {cls.INTEGER}:
                return cls.INTEGER_ARRAY
            if kinds == {cls.DOUBLE}:
                return cls.DOUBLE_ARRAY
            if kinds == {cls.STRING}:
                return cls.STRING_ARRAY
            if not kinds:
                raise InvalidParameterTypeException("an empty list has no parameter type: declare it with a typed default")
            raise InvalidParameterTypeException(f"parameter arrays hold one type, got {sorted(k.name for k in kinds)}")
        raise InvalidParameterTypeException(f"{type(value).__name__} is not a parameter type")


class Parameter:
    """rclpy.parameter.Parameter: a name, a type and a value."""

    Type = ParameterType

    def __init__(self, name: str, type_: ParameterType | None = None, value: Any = None) -> None:
        if type_ is None:
            type_ = ParameterType.from_parameter_value(value)
        elif value is not None and value != [] and ParameterType.from_parameter_value(value) != type_:
            raise InvalidParameterTypeException(
                f"parameter {name!r}: value {value!r} is not of type {type_.name}")
        self._name = name
        self._type = ParameterType(type_)
        self._value = list(value) if isinstance(value, tuple) else value

    @property
    def name(self) -> str:
        return self._name

    @property
    def type_(self) -> ParameterType:
        return self._type

    @property
    def value(self) -> Any:
        return self._value

    def __repr__(self) -> str:
        return f"Parameter({self._name!r}, {self._type.name}, {self._value!r})"


class SetParametersResult:
    def __init__(self, successful: bool, reason: str = "") -> None:
        self.successful = successful
        self.reason = reason


def checked(name: str, declared: ParameterType, value: Any, source: str) -> Any:
    """``value`` if it fits a parameter declared with type ``declared``, else a clear error."""
    if declared == ParameterType.NOT_SET:
        return value
    if value == [] and declared in (ParameterType.BOOL_ARRAY, ParameterType.INTEGER_ARRAY,
                                    ParameterType.DOUBLE_ARRAY, ParameterType.STRING_ARRAY):
        return []
    got = ParameterType.from_parameter_value(value)
    if got != declared:
        hint = ""
        if declared == ParameterType.DOUBLE and got == ParameterType.INTEGER:
            hint = f" (write {value}.0 for a double)"
        raise InvalidParameterTypeException(
            f"parameter {name!r} is declared {declared.name} but {source} gives {got.name} {value!r}{hint}")
    return list(value) if isinstance(value, tuple) else value
