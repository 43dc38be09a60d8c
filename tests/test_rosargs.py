"""ROS 2 command-line arguments, names and parameter files, checked against rcl's documented rules."""
from __future__ import annotations

import textwrap

import pytest

from vs_runtime.rosargs import (
    RemapRule,
    RosArgsError,
    expand_topic_name,
    flatten_params,
    load_params_file,
    parse_param_value,
    parse_ros_args,
    remap_topic,
    split_ros_args,
    validate_namespace,
    validate_node_name,
)


def write(tmp_path, text: str, name: str = "params.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# -- sections of the command line ----------------------------------------------------------------

def test_split_separates_user_and_ros_arguments_across_sections():
    argv = ["prog", "in.txt", "--ros-args", "-p", "a:=1", "--", "--verbose", "--ros-args", "-r", "__ns:=/x"]
    user, ros = split_ros_args(argv)
    assert user == ["prog", "in.txt", "--verbose"]
    assert ros == ["-p", "a:=1", "-r", "__ns:=/x"]


def test_a_section_runs_to_the_end_without_a_closing_double_dash():
    user, ros = split_ros_args(["prog", "--ros-args", "-p", "a:=1"])
    assert user == ["prog"] and ros == ["-p", "a:=1"]


def test_arguments_outside_ros_args_are_not_parsed():
    args = parse_ros_args(["prog", "-p", "not:=ros"])
    assert args.params == [] and args.remaps == []


# -- -p typed values ------------------------------------------------------------------------------

@pytest.mark.parametrize("text, value, kind", [
    ("3", 3, int),
    ("-7", -7, int),
    ("2.5", 2.5, float),
    ("1.0", 1.0, float),
    ("true", True, bool),
    ("False", False, bool),
    ("hello", "hello", str),
    ("'42'", "42", str),        # quoted: a string, as in YAML
    ("[1, 2, 3]", [1, 2, 3], list),
    ("[0.5, 1.5]", [0.5, 1.5], list),
    ("[a, b]", ["a", "b"], list),
])
def test_param_values_are_read_as_yaml(text, value, kind):
    got = parse_param_value(text)
    assert got == value and type(got) is kind


def test_minus_p_collects_name_value_and_optional_node_prefix():
    args = parse_ros_args(["--ros-args", "-p", "gain:=0.5", "--param", "cam:width:=640", "-p", "label:=a:=b"])
    assert args.params == [(None, "gain", 0.5), ("cam", "width", 640), (None, "label", "a:=b")]


@pytest.mark.parametrize("text, value", [("1e-3", 1e-3), ("1.0e3", 1000.0)])
def test_exponent_notation_is_a_double_as_rcl_reads_it(text, value):
    assert parse_param_value(text) == value


# -- --params-file, -r, --log-level ---------------------------------------------------------------

def test_params_file_must_exist(tmp_path):
    good = write(tmp_path, "/**: {ros__parameters: {a: 1}}\n")
    assert parse_ros_args(["--ros-args", "--params-file", str(good)]).params_files == [str(good)]
    missing = tmp_path / "nope.yaml"
    with pytest.raises(RosArgsError, match=r"nope\.yaml.*no such file"):
        parse_ros_args(["--ros-args", "--params-file", str(missing)])


def test_remaps_namespace_node_name_and_node_prefixed_rules():
    args = parse_ros_args(["--ros-args", "-r", "__ns:=/robot", "-r", "__node:=cam", "-r", "image:=camera/image_raw",
                           "--remap", "det:features:=/marco/features"])
    assert args.namespace == "/robot"
    assert args.node_name == "cam"
    assert args.remaps == [RemapRule("image", "camera/image_raw", None),
                           RemapRule("features", "/marco/features", "det")]


def test_name_is_an_alias_of_node_and_a_relative_namespace_is_made_absolute():
    args = parse_ros_args(["--ros-args", "-r", "__name:=other", "-r", "__ns:=robot"])
    assert args.node_name == "other" and args.namespace == "/robot"


def test_log_level_is_checked():
    assert parse_ros_args(["--ros-args", "--log-level", "debug"]).log_level == "DEBUG"
    with pytest.raises(RosArgsError, match="LOUD"):
        parse_ros_args(["--ros-args", "--log-level", "loud"])


def test_log_level_of_a_named_logger():
    parse_ros_args(["--ros-args", "--log-level", "talker:=debug"])


@pytest.mark.parametrize("argv, problem", [
    (["-p"], "-p needs a value"),
    (["-p", "gain"], "expected name:=value"),
    (["-p", ":=1"], "empty name"),
    (["-r", "image"], "expected name:=value"),
    (["--bogus"], "unknown ROS argument '--bogus'"),
    (["-r", "__node:=1cam"], "invalid node name '1cam'"),
    (["-r", "__node:=my-cam"], "invalid node name 'my-cam'"),
    (["-r", "__ns:=/ro-bot"], "invalid namespace"),
    (["--params-file"], "--params-file needs a value"),
])
def test_malformed_ros_arguments_are_refused_with_the_problem(argv, problem):
    with pytest.raises(RosArgsError) as info:
        parse_ros_args(["--ros-args", *argv])
    assert problem in str(info.value)


def test_names_are_validated():
    assert validate_node_name("blob_detector2") == "blob_detector2"
    for bad in ("", "2cam", "a b", "a/b", "cam-1"):
        with pytest.raises(RosArgsError):
            validate_node_name(bad)
    assert validate_namespace("/") == "/"
    assert validate_namespace("/a/b/") == "/a/b"
    for bad in ("/a//b", "/a/1b", "/a-b"):
        with pytest.raises(RosArgsError):
            validate_namespace(bad)


# -- topic names ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name, ns, fqn", [
    ("image", "/", "/image"),
    ("image", "/marco", "/marco/image"),
    ("camera/image_raw", "/marco", "/marco/camera/image_raw"),
    ("/clock", "/marco", "/clock"),
    ("~", "/marco", "/marco/det"),
    ("~/debug", "/marco", "/marco/det/debug"),
    ("~/debug", "/", "/det/debug"),
])
def test_topic_names_expand_like_rcl(name, ns, fqn):
    assert expand_topic_name(name, "det", ns) == fqn


@pytest.mark.parametrize("name", ["", "image/", "a//b", "/1st", "cam/2nd", "im age", "im-age", "{node}/x"])
def test_invalid_topic_names_are_refused(name):
    with pytest.raises(RosArgsError):
        expand_topic_name(name, "det", "/marco")


def test_tilde_must_be_followed_by_a_slash():
    with pytest.raises(RosArgsError):
        expand_topic_name("~foo", "det", "/marco")


def test_remap_rules_match_expanded_names_and_expand_the_replacement():
    rules = [RemapRule("image", "camera/image_raw"), RemapRule("/clock", "/sim/clock"), RemapRule("~/out", "/out")]
    assert remap_topic("/marco/image", rules, "det", "/marco") == "/marco/camera/image_raw"
    assert remap_topic("/clock", rules, "det", "/marco") == "/sim/clock"
    assert remap_topic("/marco/det/out", rules, "det", "/marco") == "/out"
    # a relative rule is relative to the node's namespace: it does not touch another namespace's topic
    assert remap_topic("/other/image", rules, "det", "/marco") == "/other/image"
    assert remap_topic("/marco/features", rules, "det", "/marco") == "/marco/features"


def test_node_prefixed_rules_apply_to_that_node_only_and_the_first_match_wins():
    rules = [RemapRule("image", "left", node="cam_left"), RemapRule("image", "right", node="cam_right"),
             RemapRule("image", "first"), RemapRule("image", "second")]
    assert remap_topic("/image", rules, "cam_left", "/") == "/left"
    assert remap_topic("/image", rules, "cam_right", "/") == "/right"
    assert remap_topic("/image", rules, "viewer", "/") == "/first"


# -- parameter files ------------------------------------------------------------------------------

def test_nested_keys_are_flattened_with_dots():
    assert flatten_params({"camera": {"width": 640, "pose": {"x": 0.5}}, "seed": 1}) == \
        {"camera.width": 640, "camera.pose.x": 0.5, "seed": 1}


PARAMS = """\
/**:
  ros__parameters:
    everyone: 1
    shared: from_wildcard
/**/det:
  ros__parameters:
    any_ns_det: 2
/marco/det:
  ros__parameters:
    exact: 3
    shared: from_exact
    camera: {width: 640, pose: {x: 0.5}}
/marco:
  cam:
    ros__parameters:
      nested_ns: 4
det:
  ros__parameters:
    root_only: 5
/marco/*:
  ros__parameters:
    one_token: 6
"""


@pytest.mark.parametrize("fq_node, expected", [
    ("/marco/det", {"everyone": 1, "shared": "from_exact", "any_ns_det": 2, "exact": 3, "camera.width": 640,
                    "camera.pose.x": 0.5, "one_token": 6}),
    ("/det", {"everyone": 1, "shared": "from_wildcard", "any_ns_det": 2, "root_only": 5}),
    ("/a/b/det", {"everyone": 1, "shared": "from_wildcard", "any_ns_det": 2}),
    ("/marco/cam", {"everyone": 1, "shared": "from_wildcard", "nested_ns": 4, "one_token": 6}),
    ("/marco/x/cam", {"everyone": 1, "shared": "from_wildcard"}),
    ("/cam", {"everyone": 1, "shared": "from_wildcard"}),
])
def test_parameter_file_node_keys_select_nodes(tmp_path, fq_node, expected):
    path = write(tmp_path, PARAMS)
    assert load_params_file(path, fq_node) == expected


def test_later_keys_override_earlier_ones(tmp_path):
    path = write(tmp_path, """\
        /marco/det: {ros__parameters: {a: 1}}
        /**: {ros__parameters: {a: 2}}
        """)
    assert load_params_file(path, "/marco/det") == {"a": 2}


def test_an_empty_parameter_file_gives_nothing(tmp_path):
    assert load_params_file(write(tmp_path, ""), "/det") == {}


@pytest.mark.parametrize("text, problem", [
    ("- a\n- b\n", "top level must map node names"),
    ("det: 3\n", "det must hold ros__parameters"),
    ("det: {ros__parameters: 5}\n", "det.ros__parameters must be a mapping"),
    ("det: {ros__parameters: {a: [1, 2}}\n", "expected ',' or ']'"),
])
def test_bad_parameter_files_are_refused_naming_the_file(tmp_path, text, problem):
    path = write(tmp_path, text, "bad.yaml")
    with pytest.raises(RosArgsError) as info:
        load_params_file(path, "/det")
    assert str(path) in str(info.value) and problem in str(info.value)


def test_a_missing_parameter_file_is_refused_naming_it(tmp_path):
    with pytest.raises(RosArgsError, match="gone.yaml"):
        load_params_file(tmp_path / "gone.yaml", "/det")


def test_exponent_notation_in_a_parameter_file_is_a_double(tmp_path):
    path = write(tmp_path, "/**: {ros__parameters: {tol: 1e-3}}\n")
    assert load_params_file(path, "/det") == {"tol": 1e-3}


# -- rules as a node applies them (global arguments of the process, local ones of the node) ---------

def _node(global_args: list[str], cli_args: list[str] | None = None, **kw):
    from vs_runtime.embedded.context import Context
    from vs_runtime.embedded.node import Node

    ctx = Context()
    ctx.init(["prog", "--ros-args", *global_args])
    return ctx, Node("det", context=ctx, enable_rosout=False, cli_args=cli_args, **kw)


def test_a_node_resolves_names_with_its_namespace_and_remaps():
    ctx, node = _node(["-r", "__ns:=/marco", "-r", "image:=camera/image_raw", "-r", "sim:image:=elsewhere"])
    try:
        assert node.get_namespace() == "/marco" and node.get_fully_qualified_name() == "/marco/det"
        assert node.resolve_topic_name("image") == "/marco/camera/image_raw"
        assert node.resolve_topic_name("image", only_expand=True) == "/marco/image"
        assert node.resolve_topic_name("~/debug") == "/marco/det/debug"
    finally:
        ctx.shutdown()


def test_node_arguments_rename_the_node_over_global_ones():
    ctx, node = _node(["-r", "__node:=global_name"], ["-r", "__node:=local_name", "-r", "__ns:=/local"])
    try:
        assert node.get_fully_qualified_name() == "/local/local_name"
    finally:
        ctx.shutdown()


def test_node_remap_rules_take_precedence_over_global_ones():
    ctx, node = _node(["-r", "image:=global_image"], ["-r", "image:=local_image"])
    try:
        assert node.resolve_topic_name("image") == "/local_image"
    finally:
        ctx.shutdown()
