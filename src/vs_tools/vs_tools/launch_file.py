"""ROS 2 YAML launch files (launch_ros's frontend, ``*.launch.yaml``) read into the nodes `vs launch` starts.

The very files ``ros2 launch`` runs; this reader takes the part of the schema the scenarios use, with
ROS 2's meaning, and refuses the rest by name (so a file never means one thing here and another there)::

    launch:
      - arg: {name: driver, default: sim, description: ..., choice: [{value: sim}, {value: hardware}]}
      - let: {name: config, value: $(dirname)/..}
      - include: {file: $(dirname)/other.launch.yaml, arg: [{name: driver, value: $(var driver)}]}
      - group:                          # scoped (the default): what it sets ends with it
          if: $(equals $(var driver) sim)
          children:
            - push-ros-namespace: {namespace: marco}
            - set_parameters_from_file: {filename: $(var config)/marco.yaml}   # every node in scope
            - node: {pkg: vs_sim, exec: sim, name: sim, namespace: ..., output: screen, on_exit: shutdown,
                     param: [{from: FILE}, {name: robot.x, value: $(var x)}], remap: [{from: a, to: b}],
                     env: [{name: VS_RUNTIME, value: dds}], ros_args: ..., if: ..., unless: ...}

Substitutions: $(var NAME), $(env NAME [DEFAULT]), $(dirname), $(find-pkg-share PKG), $(eval EXPR),
$(equals A B), $(not-equals A B), $(not X), $(and X Y), $(or X Y), $(any X ...), $(all X ...). A string
parameter value is typed by YAML after substitution, as launch_ros types it. Beyond ros2 launch, a
node without ``on_exit: shutdown`` is the only kind that may end while the graph runs, arguments the
file does not declare are refused, and every package, executable, name and file is checked before
anything starts. An include is read in a scope of its own, like a group.
"""
from __future__ import annotations

import math
import os
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import yaml

from vs_common.config_files import package_share
from vs_common.entry_points import PACKAGES, node_module
from vs_runtime.rosargs import RosArgsError, validate_namespace, validate_node_name
from vs_tools.launcher import NodeSpec


class LaunchFileError(ValueError):
    """A launch file that cannot be launched; the message names the file and the problem."""


def parse_launch_arguments(items: list[str]) -> dict[str, str]:
    """``name:=value`` words of a command line as a mapping."""
    out = {}
    for item in items:
        if ":=" not in item:
            raise LaunchFileError(f"launch argument {item!r}: expected name:=value")
        k, v = item.split(":=", 1)
        out[k] = v
    return out


def find_launch_file(package: str, name: str) -> Path:
    """The file called ``name`` anywhere in ``package``'s share, as ``ros2 launch PACKAGE NAME`` finds it."""
    try:
        share = package_share(package)
    except LookupError as exc:
        raise LaunchFileError(str(exc)) from None
    # links followed: in the source tree, src/vs_common/config links to the repository's config/
    found = sorted(Path(d) / name for d, _, files in os.walk(share, followlinks=True) if name in files)
    if len(found) != 1:
        raise LaunchFileError(f"{'no' if not found else 'more than one'} file {name!r} in {share} "
                              f"(package {package}){': ' + ', '.join(map(str, found)) if found else ''}")
    return found[0].resolve()


def load_launch_file(path: str | Path, arguments: dict[str, str] | None = None) -> list[NodeSpec]:
    """The nodes a launch file starts with these launch arguments, every field checked."""
    path = Path(path)
    given = dict(arguments or {})
    reader = _Reader()
    top = _Scope(dict(given), None, [], path.resolve().parent)
    reader.read_file(path, top, declared := set())
    undeclared = set(given) - declared
    if undeclared:
        raise LaunchFileError(f"{path}: no launch argument(s) {sorted(undeclared)}; this file takes {sorted(declared)}")
    return reader.specs


# -- substitutions ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Sub:
    """``$(name arg ...)``; each argument a list of parts (text or another _Sub)."""

    name: str
    args: tuple


def parse_substitutions(text: str) -> list:
    """``text`` as parts: plain strings and :class:`_Sub` (launch's frontend grammar, without its lark)."""
    return _fragments(text, 0, top=True)[0]


def _fragments(text: str, i: int, top: bool, quote: str = "") -> tuple[list, int]:
    """Parts from ``i`` to the end (top), to the closing quote, or to a space or ')' (an argument)."""
    parts: list = []
    buf = ""
    while i < len(text):
        c = text[i]
        if c == "\\" and i + 1 < len(text) and text[i + 1] in "$()'\"\\":
            buf, i = buf + text[i + 1], i + 2
            continue
        if text.startswith("$(", i):
            if buf:
                parts.append(buf)
                buf = ""
            sub, i = _substitution(text, i + 2)
            parts.append(sub)
            continue
        if not top:
            if quote and c == quote:
                break
            if not quote and c in " )":
                break
            if not quote and c in "'\"" and not buf and not parts:
                inner, i = _fragments(text, i + 1, top=False, quote=c)
                if i >= len(text):
                    raise ValueError(f"unclosed {c} in {text!r}")
                return inner, i + 1
        buf, i = buf + c, i + 1
    if buf:
        parts.append(buf)
    return parts, i


def _substitution(text: str, i: int) -> tuple[_Sub, int]:
    start = i
    while i < len(text) and (text[i].isalnum() or text[i] in "_-"):
        i += 1
    name = text[start:i]
    if not name:
        raise ValueError(f"a substitution without a name at {text[start - 2:]!r}")
    args = []
    while i < len(text) and text[i] == " ":
        arg, i = _fragments(text, i + 1, top=False)
        args.append(tuple(arg))
    if i >= len(text) or text[i] != ")":
        raise ValueError(f"unclosed $({name} in {text!r}")
    return _Sub(name, tuple(args)), i + 1


def _as_bool(value: str, what: str) -> bool:
    v = value.strip().lower()
    if v in ("true", "1"):
        return True
    if v in ("false", "0"):
        return False
    raise ValueError(f"{what} is {value!r}, not one of true, false, 1, 0")


def _equals(a: str, b: str) -> bool:
    # launch's EqualsSubstitution: booleans as booleans, numbers as numbers, else the strings
    bools = ("true", "false", "1", "0")
    if a.lower() in bools and b.lower() in bools:
        return _as_bool(a, "") == _as_bool(b, "")
    try:
        return math.isclose(float(a), float(b))
    except ValueError:
        return a == b


def _text(flag: bool) -> str:
    return "true" if flag else "false"


def _find_pkg_share(package: str) -> str:
    try:
        return str(package_share(package))
    except LookupError as exc:
        raise ValueError(str(exc)) from None


_BOOLEAN: dict[str, tuple[int | None, Callable[[list[str]], str]]] = {
    "equals": (2, lambda a: _text(_equals(a[0], a[1]))),
    "not-equals": (2, lambda a: _text(not _equals(a[0], a[1]))),
    "not": (1, lambda a: _text(not _as_bool(a[0], "$(not)'s argument"))),
    "and": (2, lambda a: _text(all([_as_bool(x, "an argument of $(and)") for x in a]))),
    "or": (2, lambda a: _text(any([_as_bool(x, "an argument of $(or)") for x in a]))),
    "any": (None, lambda a: _text(any([_as_bool(x, "an argument of $(any)") for x in a]))),
    "all": (None, lambda a: _text(all([_as_bool(x, "an argument of $(all)") for x in a]))),
    "find-pkg-share": (1, lambda a: _find_pkg_share(a[0])),
    # launch's PythonExpression: the math module's names at hand
    "eval": (1, lambda a: str(eval(a[0], {}, vars(math)))),  # noqa: S307 (a launch file is code, as in ROS 2)
}


# -- the reader -------------------------------------------------------------------------------------

@dataclass
class _Scope:
    """What a group or an included file sees and may change (launch configurations, ROS 2 calls them)."""

    vars: dict[str, str]
    ros_namespace: str | None
    global_params: list[str]
    dirname: Path

    def child(self, dirname: Path | None = None) -> "_Scope":
        return _Scope(dict(self.vars), self.ros_namespace, list(self.global_params), dirname or self.dirname)


def _prefix_namespace(base: str | None, ns: str) -> str:
    """launch_ros's prefix_namespace: a relative ``ns`` under ``base``, an absolute one as it is."""
    if not base or ns.startswith("/"):
        return ns
    return ("" if base == "/" else base.rstrip("/")) + "/" + ns


_COMMON = {"if", "unless"}
_ATTRS = {
    "arg": {"name", "default", "description", "choice"},
    "let": {"name", "value"},
    "include": {"file", "arg"},
    "group": {"scoped", "children"},
    "push-ros-namespace": {"namespace"},
    "push_ros_namespace": {"namespace"},
    "set_parameters_from_file": {"filename"},
    "node": {"pkg", "exec", "name", "namespace", "param", "remap", "env", "ros_args", "output", "on_exit"},
}
_OUTPUTS = ("screen", "log", "both")


@dataclass
class _Entity:
    """One entity of a file: its type, attributes and where it is, for the errors."""

    kind: str
    attrs: Any
    where: str
    file: Path

    def fail(self, problem: str) -> LaunchFileError:
        return LaunchFileError(f"{self.file}: {self.where}: {problem}")


class _Reader:
    def __init__(self) -> None:
        self.specs: list[NodeSpec] = []
        self._names: set[tuple[str, str]] = set()
        self._files: list[Path] = []

    # -- files and entities --
    def read_file(self, path: Path, scope: _Scope, declared: set[str]) -> None:
        where = str(path)
        if path.resolve() in self._files:
            raise LaunchFileError(f"{where}: includes itself (through {' -> '.join(map(str, self._files))})")
        try:
            doc = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise LaunchFileError(f"{where}: {exc.strerror}") from None
        except yaml.YAMLError as exc:
            raise LaunchFileError(f"{where}: not valid YAML: {exc}") from None
        if not isinstance(doc, dict) or list(doc) != ["launch"]:
            raise LaunchFileError(f"{where}: a launch file is a mapping with one key, 'launch', holding a list of "
                                  f"entities")
        if not isinstance(doc["launch"], list) or not doc["launch"]:
            raise LaunchFileError(f"{where}: 'launch' must be a non-empty list of entities")
        self._files.append(path.resolve())
        try:
            self._entities(doc["launch"], "launch", path, scope, declared)
        finally:
            self._files.pop()

    def _entities(self, items: list, where: str, file: Path, scope: _Scope, declared: set[str]) -> None:
        for i, item in enumerate(items):
            ctx = f"{where}[{i}]"
            if not isinstance(item, dict) or len(item) != 1:
                raise LaunchFileError(f"{file}: {ctx}: an entity is a mapping with one key, its type "
                                      f"(one of {', '.join(_ATTRS)}), got {item!r}")
            (kind, attrs), = item.items()
            if kind not in _ATTRS:
                raise LaunchFileError(f"{file}: {ctx}: entity {kind!r} is not one vs launch reads "
                                      f"(it reads {', '.join(_ATTRS)})")
            entity = _Entity(kind, attrs, f"{ctx} {kind}", file)
            if kind == "group" and isinstance(attrs, list):
                entity.attrs = {"children": attrs}
            if not isinstance(entity.attrs, dict):
                raise entity.fail(f"its attributes must be a mapping, got {attrs!r}")
            unknown = set(entity.attrs) - _ATTRS[kind] - _COMMON
            if unknown:
                raise entity.fail(f"unexpected key(s) {sorted(unknown)} (a {kind} here takes "
                                  f"{sorted(_ATTRS[kind] | _COMMON)})")
            if kind == "arg":
                declared.add(str(entity.attrs.get("name")))
            if self._condition(entity, scope):
                getattr(self, "_" + kind.replace("-", "_"))(entity, scope, declared)

    # -- attribute access, checked as ROS 2's YAML frontend checks it --
    def _raw(self, e: _Entity, key: str, required: bool = True, types: tuple = (str,)) -> Any:
        if key not in e.attrs:
            if required:
                raise e.fail(f"has no {key!r}")
            return None
        value = e.attrs[key]
        if not isinstance(value, types) or (bool not in types and isinstance(value, bool)):
            raise e.fail(f"{key!r} must be {' or '.join(t.__name__ for t in types)} (ros2 launch refuses anything "
                         f"else: quote it), got {value!r}")
        return value

    def _subst(self, e: _Entity, key: str, scope: _Scope, required: bool = True) -> str | None:
        raw = self._raw(e, key, required)
        return None if raw is None else self.perform(raw, e, scope, key)

    def perform(self, text: str, e: _Entity, scope: _Scope, what: str) -> str:
        try:
            parts = parse_substitutions(text)
        except ValueError as exc:
            raise e.fail(f"{what}: {exc}") from None
        return self._join(parts, e, scope, what)

    def _join(self, parts, e: _Entity, scope: _Scope, what: str) -> str:
        return "".join(p if isinstance(p, str) else self._one(p, e, scope, what) for p in parts)

    def _one(self, sub: _Sub, e: _Entity, scope: _Scope, what: str) -> str:
        args = [self._join(a, e, scope, what) for a in sub.args]
        if sub.name == "var":
            if len(args) != 1:
                raise e.fail(f"{what}: $(var) takes one name, got {args}")
            if args[0] not in scope.vars:
                raise e.fail(f"{what} uses $(var {args[0]}), which no arg or let before it sets")
            return scope.vars[args[0]]
        if sub.name == "env":
            if len(args) not in (1, 2):
                raise e.fail(f"{what}: $(env) takes a name and maybe a default, got {args}")
            if args[0] not in os.environ and len(args) == 1:
                raise e.fail(f"{what} uses $(env {args[0]}), which is not set (give a default: $(env NAME DEFAULT))")
            return os.environ.get(args[0], args[-1])
        if sub.name == "dirname":
            return str(scope.dirname)
        if sub.name not in _BOOLEAN:
            raise e.fail(f"{what}: substitution $({sub.name}) is not one vs launch reads (it reads var, env, dirname, "
                         f"{', '.join(_BOOLEAN)})")
        count, fn = _BOOLEAN[sub.name]
        if count is not None and len(args) != count:
            raise e.fail(f"{what}: $({sub.name}) takes {count} argument(s), got {args}")
        try:
            return fn(args)
        except Exception as exc:  # a bad expression in $(eval) may raise anything
            raise e.fail(f"{what}: $({sub.name} {' '.join(args)}): {exc}") from None

    def _condition(self, e: _Entity, scope: _Scope) -> bool:
        if "if" in e.attrs and "unless" in e.attrs:
            raise e.fail("has both 'if' and 'unless' (ros2 launch refuses that too)")
        for key, want in (("if", True), ("unless", False)):
            text = self._subst(e, key, scope, required=False)
            if text is not None:
                try:
                    return _as_bool(text, f"its {key!r}") == want
                except ValueError as exc:
                    raise e.fail(str(exc)) from None
        return True

    def _entity_list(self, e: _Entity, key: str, keys: set[str]) -> list[dict]:
        items = e.attrs.get(key) or []
        if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
            raise e.fail(f"{key!r} must be a list of mappings, got {items!r}")
        for item in items:
            if not set(item) <= keys:
                raise e.fail(f"{key!r} entry {item!r}: unexpected key(s) {sorted(set(item) - keys)} "
                             f"(it takes {sorted(keys)})")
        return items

    def _item(self, e: _Entity, item: dict, key: str, scope: _Scope) -> str:
        sub = _Entity(e.kind, item, e.where, e.file)
        return self._subst(sub, key, scope)

    def _file(self, e: _Entity, name: str, what: str) -> str:
        p = Path(name)
        if not p.is_file():
            raise e.fail(f"{what} {name} not found")
        return str(p.resolve())

    # -- the entities --
    def _arg(self, e: _Entity, scope: _Scope, declared: set[str]) -> None:
        name = self._raw(e, "name")
        if name not in scope.vars:
            default = self._subst(e, "default", scope, required=False)
            if default is None:
                raise e.fail(f"argument {name!r} has no default and was not given ({name}:=VALUE)")
            scope.vars[name] = default
        choices = [self._item(e, c, "value", scope) for c in self._entity_list(e, "choice", {"value"})]
        if choices and scope.vars[name] not in choices:
            raise e.fail(f"argument {name!r} is {scope.vars[name]!r}, not one of {choices}")
        self._raw(e, "description", required=False)

    def _let(self, e: _Entity, scope: _Scope, declared: set[str]) -> None:
        scope.vars[self._subst(e, "name", scope)] = self._subst(e, "value", scope)

    def _include(self, e: _Entity, scope: _Scope, declared: set[str]) -> None:
        path = Path(self._file(e, self._subst(e, "file", scope), "included file"))
        inner = scope.child(path.parent)
        for item in self._entity_list(e, "arg", {"name", "value"}):
            inner.vars[self._item(e, item, "name", scope)] = self._item(e, item, "value", scope)
        self.read_file(path, inner, set())

    def _group(self, e: _Entity, scope: _Scope, declared: set[str]) -> None:
        scoped = self._raw(e, "scoped", required=False, types=(bool,))
        children = e.attrs.get("children")
        if not isinstance(children, list):
            raise e.fail(f"'children' must be a list of entities, got {children!r}")
        self._entities(children, e.where, e.file, scope if scoped is False else scope.child(), declared)

    def _push_ros_namespace(self, e: _Entity, scope: _Scope, declared: set[str]) -> None:
        scope.ros_namespace = _prefix_namespace(scope.ros_namespace, self._subst(e, "namespace", scope))

    def _set_parameters_from_file(self, e: _Entity, scope: _Scope, declared: set[str]) -> None:
        scope.global_params.append(self._file(e, self._subst(e, "filename", scope), "parameter file"))

    def _node(self, e: _Entity, scope: _Scope, declared: set[str]) -> None:
        package, executable = self._subst(e, "pkg", scope), self._subst(e, "exec", scope)
        if package not in PACKAGES:
            raise e.fail(f"unknown package {package!r}; expected one of {list(PACKAGES)}")
        if not _module_exists(node_module(package, executable)):
            raise e.fail(f"package {package} has no executable {executable!r}")
        name = self._checked(e, validate_node_name, self._subst(e, "name", scope, required=False) or executable)
        e.where += f" ({name})"
        ns = self._subst(e, "namespace", scope, required=False)
        ns = self._checked(e, validate_namespace, _prefix_namespace(scope.ros_namespace, ns or "") or "/")
        if (ns, name) in self._names:
            raise e.fail(f"two nodes named {ns.rstrip('/')}/{name}")
        self._names.add((ns, name))
        on_exit = self._subst(e, "on_exit", scope, required=False)
        if on_exit not in (None, "shutdown"):
            raise e.fail(f"on_exit is {on_exit!r}; ros2 launch knows only 'shutdown'")
        output = self._subst(e, "output", scope, required=False)
        if output not in (None, *_OUTPUTS):
            raise e.fail(f"output is {output!r}, not one of {list(_OUTPUTS)} (vs launch prints every node's, prefixed)")
        files, inline = list(scope.global_params), {}
        for item in self._entity_list(e, "param", {"name", "value", "from", "param"}):
            if "from" in item:
                if inline:
                    raise e.fail("a parameter file after a parameter value: vs launch passes a node's files first, "
                                 "then its own values (under its full name); list the files first")
                if set(item) != {"from"}:
                    raise e.fail(f"param {item!r}: 'from' stands alone")
                files.append(self._file(e, self._item(e, item, "from", scope), "parameter file"))
            else:
                inline.update(self._params(e, item, scope, ""))
        remaps = {self._item(e, r, "from", scope): self._item(e, r, "to", scope)
                  for r in self._entity_list(e, "remap", {"from", "to"})}
        env = {self._item(e, v, "name", scope): self._item(e, v, "value", scope)
               for v in self._entity_list(e, "env", {"name", "value"})}
        ros_args = self._subst(e, "ros_args", scope, required=False)
        self.specs.append(NodeSpec(package, executable, name, ns, files, inline, remaps, on_exit == "shutdown",
                                   shlex.split(ros_args or ""),
                                   stop_first=(package, executable) == ("vs_tools", "recorder"), env=env))

    def _params(self, e: _Entity, item: dict, scope: _Scope, prefix: str) -> dict[str, Any]:
        """One ``param`` entry ({name, value} or {name, param: [...]}) as flat dotted names."""
        name = prefix + self._item(e, item, "name", scope)
        if ("value" in item) == ("param" in item):
            raise e.fail(f"param {name!r}: give a value or nested params (one of them)")
        if "param" in item:
            nested = _Entity(e.kind, item, e.where, e.file)
            out: dict[str, Any] = {}
            for sub in self._entity_list(nested, "param", {"name", "value", "param"}):
                out.update(self._params(e, sub, scope, name + "."))
            return out
        return {name: self._value(e, item["value"], scope, name)}

    def _value(self, e: _Entity, value: Any, scope: _Scope, name: str) -> Any:
        if isinstance(value, list):
            return [self._value(e, v, scope, name) if isinstance(v, str) else v for v in value]
        if not isinstance(value, str):
            if not isinstance(value, (bool, int, float)):
                raise e.fail(f"param {name!r}: a value is a scalar or a list, got {value!r}")
            return value
        text = self.perform(value, e, scope, f"param {name!r}")
        # launch_ros types a string by YAML's rules once substituted: "30" is an int, "true" a bool
        try:
            typed = yaml.safe_load(text) if text else text
        except yaml.YAMLError:
            return text
        if isinstance(typed, dict) or typed is None and text:
            raise e.fail(f"param {name!r}: {text!r} is not a scalar or a list")
        return typed

    def _checked(self, e: _Entity, check: Callable[[str], str], value: str) -> str:
        try:
            return check(value)
        except RosArgsError as exc:
            raise e.fail(str(exc)) from None


def _module_exists(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False
