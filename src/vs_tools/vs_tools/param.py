"""``vs param``: what ``ros2 param list|get|set|dump`` does, over the parameter services of rclpy nodes.

The services (``<node>/list_parameters``, ``get_parameters``, ``set_parameters``,
``describe_parameters``, rcl_interfaces) exist only on rclpy nodes, so this module is rclpy only and
imports it at once: ``vs param`` reports a missing rclpy when this import fails. A node of the
embedded runtime (``VS_RUNTIME=dds``) is in the graph but serves nothing; it is named as such.

Every wait is bounded by the caller's ``timeout``: a node that never answers is an error, not a hang.
"""
from __future__ import annotations

import time

import rclpy
import yaml
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue, SetParametersResult
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import PARAMETER_SEPARATOR_STRING, get_parameter_value, parameter_value_to_python

# ros2 param get's labels, by ParameterType
VALUE_LABELS = {
    ParameterType.PARAMETER_BOOL: "Boolean value is:",
    ParameterType.PARAMETER_INTEGER: "Integer value is:",
    ParameterType.PARAMETER_DOUBLE: "Double value is:",
    ParameterType.PARAMETER_STRING: "String value is:",
    ParameterType.PARAMETER_BYTE_ARRAY: "Byte values are:",
    ParameterType.PARAMETER_BOOL_ARRAY: "Boolean values are:",
    ParameterType.PARAMETER_INTEGER_ARRAY: "Integer values are:",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "Double values are:",
    ParameterType.PARAMETER_STRING_ARRAY: "String values are:",
}

# ros2 param list --param-type's names, by ParameterType
TYPE_NAMES = {
    ParameterType.PARAMETER_NOT_SET: "not set",
    ParameterType.PARAMETER_BOOL: "boolean",
    ParameterType.PARAMETER_INTEGER: "integer",
    ParameterType.PARAMETER_DOUBLE: "double",
    ParameterType.PARAMETER_STRING: "string",
    ParameterType.PARAMETER_BYTE_ARRAY: "byte array",
    ParameterType.PARAMETER_BOOL_ARRAY: "boolean array",
    ParameterType.PARAMETER_INTEGER_ARRAY: "integer array",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "double array",
    ParameterType.PARAMETER_STRING_ARRAY: "string array",
}

_POLL_S = 0.05


class ParamError(Exception):
    """Why ``vs param`` cannot do what was asked, in one line (node missing, no services, no answer)."""


def absolute_node_name(name: str) -> str:
    """``marco/sim`` and ``/marco/sim`` name the same node, as in ros2cli."""
    return name if name.startswith("/") else "/" + name


def _split(full_name: str) -> tuple[str, str]:
    namespace, _, base = full_name.rpartition("/")
    return namespace or "/", base


def node_names(node: Node, include_hidden: bool = False) -> list[str]:
    """Fully qualified names of the nodes in the graph, but ``node``; hidden ones (``_name``) as asked."""
    me = node.get_fully_qualified_name()
    names = {n for n in node.get_fully_qualified_node_names() if n != me}
    if not include_hidden:
        names = {n for n in names if not _split(n)[1].startswith("_")}
    return sorted(names)


def wait_for_node(node: Node, full_name: str, timeout: float) -> None:
    """Return once ``full_name`` is in the graph; ParamError after ``timeout`` s."""
    end = time.monotonic() + timeout
    # rmw keeps the graph up to date in its own threads: polling needs no spinning
    while full_name not in node.get_fully_qualified_node_names():
        if time.monotonic() >= end:
            raise ParamError(f"Node not found: {full_name} (not in the graph of ROS_DOMAIN_ID "
                             f"{node.context.get_domain_id()} within {timeout:.1f} s)")
        time.sleep(_POLL_S)


def no_parameter_services_reason(node: Node, full_name: str) -> str:
    """Why ``full_name``, a node in the graph, serves no parameters."""
    namespace, base = _split(full_name)
    try:
        services = node.get_service_names_and_types_by_node(base, namespace)
    except Exception:  # rclpy raises NodeNameNonExistentError if the node left meanwhile
        services = []
    if services:
        # an rclpy node always has its type-description service: this one was made without parameter services
        return f"{full_name} has no parameter services (it was created with start_parameter_services=False)"
    # the embedded runtime has no services at all, and rclpy nodes always have some
    return (f"{full_name} has no parameter services: it runs on the embedded runtime (VS_RUNTIME=dds), "
            "which offers parameters only at start (--ros-args -p / --params-file)")


def _client(node: Node, srv_type, full_name: str, service: str, timeout: float):
    client = node.create_client(srv_type, f"{full_name}/{service}")
    # service_is_ready means the client's endpoints are matched: a request sent earlier may be lost
    if not client.wait_for_service(timeout_sec=timeout):
        node.destroy_client(client)
        raise ParamError(no_parameter_services_reason(node, full_name))
    return client


def _call(node: Node, srv_type, full_name: str, service: str, request, timeout: float):
    end = time.monotonic() + timeout
    client = _client(node, srv_type, full_name, service, timeout)
    try:
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=max(0.0, end - time.monotonic()))
        if not future.done():
            client.remove_pending_request(future)
            raise ParamError(f"no answer from {client.srv_name} within {timeout:.1f} s")
        if future.exception() is not None:
            raise ParamError(f"{client.srv_name} failed: {future.exception()}")
        return future.result()
    finally:
        node.destroy_client(client)


def list_parameters(node: Node, full_name: str, prefixes: list[str] | None = None,
                    timeout: float = 5.0) -> list[str]:
    """The node's parameter names, sorted (those under ``prefixes`` only, when given)."""
    request = ListParameters.Request(prefixes=list(prefixes or []))
    return sorted(_call(node, ListParameters, full_name, "list_parameters", request, timeout).result.names)


def parameter_types(node: Node, full_name: str, names: list[str], timeout: float = 5.0) -> dict[str, str]:
    """name -> ros2's type name (``integer``, ``double array``, ...), from the node's descriptors."""
    response = _call(node, DescribeParameters, full_name, "describe_parameters",
                     DescribeParameters.Request(names=names), timeout)
    return {d.name: TYPE_NAMES.get(d.type, f"unknown type {d.type}") for d in response.descriptors}


def get_parameters(node: Node, full_name: str, names: list[str], timeout: float = 5.0) -> list[ParameterValue]:
    """The values of ``names``, in order; empty when any is undeclared (rclpy answers so)."""
    response = _call(node, GetParameters, full_name, "get_parameters", GetParameters.Request(names=names), timeout)
    return list(response.values)


def set_parameter(node: Node, full_name: str, name: str, value_text: str,
                  timeout: float = 5.0) -> SetParametersResult:
    """Set ``name`` from the command-line text ``value_text``, read as YAML like ros2cli
    (``true`` a bool, ``3`` an integer, ``0.5`` a double, ``[1, 2]`` an integer array, else a string)."""
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=get_parameter_value(value_text))])
    return _call(node, SetParameters, full_name, "set_parameters", request, timeout).results[0]


def value_line(value: ParameterValue, hide_type: bool = False) -> str:
    """What ``ros2 param get`` prints for ``value``: ``Integer value is: 5``."""
    if value.type == ParameterType.PARAMETER_NOT_SET:
        return "None" if hide_type else "Parameter not set."
    python = parameter_value_to_python(value)
    return str(python) if hide_type else f"{VALUE_LABELS[value.type]} {python}"


def set_result_line(result: SetParametersResult) -> str:
    """What ``ros2 param set`` prints: success, or the node's reason for refusing."""
    line = "Set parameter successful" if result.successful else "Setting parameter failed"
    return f"{line}: {result.reason}" if result.reason else line


def nest(flat: dict[str, object]) -> dict[str, object]:
    """``{"blobs.threshold": 100}`` -> ``{"blobs": {"threshold": 100}}``, the shape ros2 param dump writes."""
    tree: dict[str, object] = {}
    for name, value in flat.items():
        *groups, leaf = name.split(PARAMETER_SEPARATOR_STRING)
        branch = tree
        for group in groups:
            branch = branch.setdefault(group, {})
        branch[leaf] = value
    return tree


def dump_parameters(node: Node, full_name: str, timeout: float = 5.0) -> str:
    """ROS 2 parameter YAML of the node's current values, ``/ns/node: {ros__parameters: {...}}``,
    which ``--params-file`` reads back."""
    end = time.monotonic() + timeout
    names = list_parameters(node, full_name, timeout=timeout)
    values = get_parameters(node, full_name, names, timeout=max(0.1, end - time.monotonic()))
    if len(values) != len(names):
        raise ParamError(f"{full_name} answered {len(values)} values for {len(names)} parameters")
    flat = {name: parameter_value_to_python(value) for name, value in zip(names, values)}
    return yaml.dump({full_name: {"ros__parameters": nest(flat)}}, default_flow_style=False)
