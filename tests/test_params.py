"""Node parameters of the embedded runtime, with rclpy's rules: declared before use, typed by the default,
overridden from the command line."""
from __future__ import annotations

import textwrap

import pytest

from vs_runtime.embedded.context import Context
from vs_runtime.embedded.node import Node
from vs_runtime.embedded.params import (
    InvalidParameterTypeException,
    Parameter,
    ParameterAlreadyDeclaredException,
    ParameterNotDeclaredException,
    ParameterType,
    SetParametersResult,
)


@pytest.fixture
def make_node():
    """Nodes on private contexts (no DDS participant is ever created: no rosout, no sim time)."""
    contexts = []

    def make(*ros_args: str, name: str = "det", **kw) -> Node:
        ctx = Context()
        ctx.init(["prog", "--ros-args", *ros_args] if ros_args else ["prog"])
        contexts.append(ctx)
        return Node(name, context=ctx, enable_rosout=False, **kw)

    yield make
    for ctx in contexts:
        ctx.shutdown()


def params_file(tmp_path, text: str, name: str = "p.yaml") -> str:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return str(path)


# -- declare / get ----------------------------------------------------------------------------------

@pytest.mark.parametrize("default, kind", [
    (True, ParameterType.BOOL), (3, ParameterType.INTEGER), (0.5, ParameterType.DOUBLE),
    ("dark", ParameterType.STRING), (b"\x01\x02", ParameterType.BYTE_ARRAY), ([True, False], ParameterType.BOOL_ARRAY),
    ([1, 2], ParameterType.INTEGER_ARRAY), ([0.1, 0.2], ParameterType.DOUBLE_ARRAY),
    (["a"], ParameterType.STRING_ARRAY),
])
def test_declared_parameters_are_typed_by_their_default(make_node, default, kind):
    node = make_node()
    param = node.declare_parameter("p", default)
    assert param.type_ == kind
    assert node.get_parameter("p").value == default
    assert node.has_parameter("p")


def test_a_tuple_default_is_stored_as_a_list(make_node):
    assert make_node().declare_parameter("xyz", (0.0, 0.5, 1.0)).value == [0.0, 0.5, 1.0]


def test_declaring_twice_is_refused(make_node):
    node = make_node()
    node.declare_parameter("gain", 0.5)
    with pytest.raises(ParameterAlreadyDeclaredException, match="'gain'"):
        node.declare_parameter("gain", 0.7)


def test_an_undeclared_parameter_is_an_error_naming_it(make_node):
    node = make_node()
    with pytest.raises(ParameterNotDeclaredException) as info:
        node.get_parameter("gian")
    assert "'gian'" in str(info.value) and "not been declared" in str(info.value)
    assert isinstance(info.value, KeyError)


def test_undeclared_parameters_read_as_not_set_when_allowed(make_node):
    node = make_node(allow_undeclared_parameters=True)
    param = node.get_parameter("anything")
    assert param.type_ == ParameterType.NOT_SET and param.value is None


def test_every_node_declares_use_sim_time_false(make_node):
    assert make_node().get_parameter("use_sim_time").value is False


def test_declare_parameters_with_a_namespace_and_prefix_lookup(make_node):
    node = make_node()
    node.declare_parameters("camera", [("width", 640), ("height", 480)])
    assert node.get_parameter("camera.width").value == 640
    assert {k: p.value for k, p in node.get_parameters_by_prefix("camera").items()} == {"width": 640, "height": 480}
    assert [p.value for p in node.get_parameters(["camera.height", "camera.width"])] == [480, 640]


# -- overrides and their precedence --------------------------------------------------------------

def test_a_params_file_overrides_the_default(make_node, tmp_path):
    path = params_file(tmp_path, """\
        /**:
          ros__parameters:
            threshold: 90
            camera: {width: 320}
        """)
    node = make_node("--params-file", path)
    assert node.declare_parameter("threshold", 100).value == 90
    assert node.declare_parameter("camera.width", 640).value == 320


def test_a_params_file_entry_for_another_node_is_ignored(make_node, tmp_path):
    path = params_file(tmp_path, "/marco/sim: {ros__parameters: {threshold: 90}}\n")
    assert make_node("--params-file", path, "-r", "__ns:=/marco").declare_parameter("threshold", 100).value == 100


def test_the_fully_qualified_name_after_remapping_selects_the_file_entry(make_node, tmp_path):
    path = params_file(tmp_path, "/marco/left: {ros__parameters: {threshold: 90}}\n")
    node = make_node("--params-file", path, "-r", "__ns:=/marco", "-r", "__node:=left", name="cam")
    assert node.get_fully_qualified_name() == "/marco/left"
    assert node.declare_parameter("threshold", 100).value == 90


def test_minus_p_overrides_a_params_file(make_node, tmp_path):
    path = params_file(tmp_path, "/**: {ros__parameters: {threshold: 90}}\n")
    node = make_node("--params-file", path, "-p", "threshold:=80")
    assert node.declare_parameter("threshold", 100).value == 80


def test_node_prefixed_minus_p_applies_to_that_node_only(make_node):
    assert make_node("-p", "det:threshold:=70", name="det").declare_parameter("threshold", 100).value == 70
    assert make_node("-p", "det:threshold:=70", name="sim").declare_parameter("threshold", 100).value == 100


def test_node_arguments_override_global_arguments(make_node, tmp_path):
    glob = params_file(tmp_path, "/**: {ros__parameters: {a: 1, b: 1}}\n", "global.yaml")
    local = params_file(tmp_path, "/**: {ros__parameters: {a: 2}}\n", "local.yaml")
    node = make_node("--params-file", glob, "-p", "c:=1", cli_args=["--params-file", local, "-p", "c:=2"])
    assert [node.declare_parameter(n, 0).value for n in ("a", "b", "c")] == [2, 1, 2]


def test_parameter_overrides_argument_wins_over_the_command_line(make_node):
    node = make_node("-p", "threshold:=80", parameter_overrides=[Parameter("threshold", value=60)])
    assert node.declare_parameter("threshold", 100).value == 60


def test_ignore_override_keeps_the_default(make_node):
    node = make_node("-p", "threshold:=80")
    assert node.declare_parameter("threshold", 100, ignore_override=True).value == 100


def test_overrides_can_declare_themselves(make_node):
    node = make_node("-p", "extra:=[1.5, 2.5]", automatically_declare_parameters_from_overrides=True)
    assert node.get_parameter("extra").value == [1.5, 2.5]
    assert node.get_parameter("extra").type_ == ParameterType.DOUBLE_ARRAY


def test_an_empty_list_override_fits_a_typed_array(make_node):
    assert make_node("-p", "ids:=[]").declare_parameter("ids", [1, 2]).value == []


def test_a_params_file_given_after_minus_p_wins_as_rcl_reads_in_order(make_node, tmp_path):
    path = params_file(tmp_path, "/**: {ros__parameters: {threshold: 90}}\n")
    assert make_node("-p", "threshold:=80", "--params-file", path).declare_parameter("threshold", 100).value == 90


# -- type mismatches ------------------------------------------------------------------------------

def test_an_integer_for_a_double_is_refused_with_a_hint(make_node):
    node = make_node("-p", "gain:=1")
    with pytest.raises(InvalidParameterTypeException) as info:
        node.declare_parameter("gain", 0.5)
    text = str(info.value)
    assert "'gain'" in text and "DOUBLE" in text and "INTEGER" in text and "1.0" in text


@pytest.mark.parametrize("override, default, got", [
    ("threshold:=dark", 100, "STRING"),
    ("threshold:=true", 100, "BOOL"),
    ("polarity:=3", "dark", "INTEGER"),
    ("xyz:=[1, 2, 3]", [0.0, 0.0, 0.0], "INTEGER_ARRAY"),
    ("flag:=1", False, "INTEGER"),
])
def test_overrides_of_the_wrong_type_are_refused_naming_both_types(make_node, override, default, got):
    node = make_node("-p", override)
    name = override.split(":=")[0]
    declared = ParameterType.from_parameter_value(default).name
    with pytest.raises(InvalidParameterTypeException) as info:
        node.declare_parameter(name, default)
    assert f"'{name}'" in str(info.value) and f"declared {declared}" in str(info.value) and got in str(info.value)


def test_a_file_value_of_the_wrong_type_is_refused(make_node, tmp_path):
    path = params_file(tmp_path, "/**: {ros__parameters: {seed: 1.5}}\n")
    with pytest.raises(InvalidParameterTypeException, match="'seed' is declared INTEGER .* DOUBLE 1.5"):
        make_node("--params-file", path).declare_parameter("seed", 1)


# -- set_parameters and callbacks -------------------------------------------------------------------

def test_set_parameters_changes_the_value(make_node):
    node = make_node()
    node.declare_parameter("gain", 0.5)
    [result] = node.set_parameters([Parameter("gain", value=0.8)])
    assert result.successful
    assert node.get_parameter("gain").value == 0.8


def test_set_parameters_of_the_wrong_type_fails_and_keeps_the_value(make_node):
    node = make_node()
    node.declare_parameter("gain", 0.5)
    [result] = node.set_parameters([Parameter("gain", value="fast")])
    assert not result.successful
    assert "'gain'" in result.reason and "DOUBLE" in result.reason and "STRING" in result.reason
    assert node.get_parameter("gain").value == 0.5


def test_set_parameters_of_an_undeclared_name_raises(make_node):
    with pytest.raises(ParameterNotDeclaredException, match="'nope'"):
        make_node().set_parameters([Parameter("nope", value=1)])


def test_a_callback_can_reject_a_change(make_node):
    node = make_node()
    node.declare_parameter("gain", 0.5)
    seen = []

    def positive_gain(params):
        seen.extend((p.name, p.value) for p in params)
        bad = [p for p in params if p.name == "gain" and p.value <= 0]
        return SetParametersResult(not bad, "gain must be positive" if bad else "")

    node.add_on_set_parameters_callback(positive_gain)
    rejected, accepted = node.set_parameters([Parameter("gain", value=-1.0), Parameter("gain", value=2.0)])
    assert not rejected.successful and rejected.reason == "gain must be positive"
    assert accepted.successful
    assert node.get_parameter("gain").value == 2.0
    assert seen == [("gain", -1.0), ("gain", 2.0)]


def test_a_rejected_change_leaves_the_old_value(make_node):
    node = make_node()
    node.declare_parameter("mode", "track")
    node.add_on_set_parameters_callback(lambda params: SetParametersResult(False, "frozen"))
    [result] = node.set_parameters([Parameter("mode", value="search")])
    assert not result.successful and result.reason == "frozen"
    assert node.get_parameter("mode").value == "track"


# -- the Parameter class ------------------------------------------------------------------------------

def test_parameter_infers_and_checks_its_type():
    assert Parameter("a", value=2).type_ == ParameterType.INTEGER
    assert Parameter("a", value=True).type_ == ParameterType.BOOL  # bool is not taken for an int
    assert Parameter("a", ParameterType.DOUBLE, 2.0).value == 2.0
    with pytest.raises(InvalidParameterTypeException, match="'a'"):
        Parameter("a", ParameterType.DOUBLE, 2)


@pytest.mark.parametrize("value, problem", [
    ([1, "a"], "one type"),
    ([1, 2.0], "one type"),
    ([], "empty list"),
    ({"x": 1}, "dict is not a parameter type"),
])
def test_values_that_are_no_parameter_type_are_refused(value, problem):
    with pytest.raises(InvalidParameterTypeException, match=problem):
        Parameter("a", value=value)
