"""Parameter files and parameter dataclasses: one source of truth, errors that name the parameter."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from uav_camera_array import config
from uav_camera_array.config import ConfigError, from_parameters, param


@dataclass(frozen=True)
class Gate:
    distance: float = param(3.0, "gate in metres", min=0.0, dynamic=True)


@dataclass(frozen=True)
class Example:
    method: str = param("spot", "which detector", choices=("spot", "vibe"))
    threshold: float = param(20.0, "threshold, DN", min=0.0, max=65535.0)
    window: int = param(5, "window, px", min=1)
    enabled: bool = param(True, "on or off")
    cameras: tuple[str, ...] = param(["cam0"], "camera names")
    origin: tuple[float, ...] | None = param(None, "optional origin")
    gate: Gate = param(Gate(), "gating")


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_defaults_when_no_parameters():
    assert from_parameters(Example, {}) == Example()


def test_nested_and_dotted_names_are_the_same_parameter():
    a = from_parameters(Example, {"gate": {"distance": 5}})
    b = from_parameters(Example, {"gate.distance": 5})
    assert a == b and a.gate.distance == 5.0


def test_node_section_overrides_wildcard_and_later_files_override_earlier(tmp_path):
    shared = write(
        tmp_path, "a.yaml", "/**:\n  ros__parameters:\n    window: 7\n    threshold: 1.0\n"
    )
    node = write(tmp_path, "b.yaml", "detector:\n  ros__parameters:\n    threshold: 9.5\n")
    params = config.load_parameters([shared, node], "detector")
    assert params == {"window": 7, "threshold": 9.5}
    assert config.load_parameters([tmp_path], "/detector") == params


@pytest.mark.parametrize(
    ("params", "needle"),
    [
        ({"threshold": -1}, "threshold: -1.0 is below the minimum 0.0"),
        ({"threshold": "x"}, "threshold: expected a number"),
        ({"window": 2.5}, "window: expected an integer"),
        ({"method": "blob"}, "method: 'blob' is not one of"),
        ({"enabled": 1}, "enabled: expected true or false"),
        ({"gate": {"distance": -2}}, "gate.distance: -2.0 is below"),
        ({"bogus": 1}, "unknown parameter bogus"),
        ({"threshold": float("nan")}, "expected a finite number"),
    ],
)
def test_bad_values_name_the_source_and_parameter(params, needle):
    with pytest.raises(ConfigError) as err:
        from_parameters(Example, params, source="config/detector.yaml: detector")
    assert str(err.value).startswith("config/detector.yaml: detector: ")
    assert needle in str(err.value)


def test_lists_become_tuples_and_optional_accepts_none():
    p = from_parameters(Example, {"cameras": ["a", "b"], "origin": [1, 2, 3]})
    assert p.cameras == ("a", "b") and p.origin == (1.0, 2.0, 3.0)
    assert from_parameters(Example, {"origin": None}).origin is None


def test_describe_lists_dotted_leaves_with_ranges():
    infos = {i.name: i for i in config.describe(Example)}
    assert set(infos) == {
        "method",
        "threshold",
        "window",
        "enabled",
        "cameras",
        "origin",
        "gate.distance",
    }
    assert infos["threshold"].min == 0.0 and infos["threshold"].max == 65535.0
    assert infos["gate.distance"].dynamic and infos["method"].choices == ("spot", "vibe")


def test_round_trip_through_plain_parameters():
    p = from_parameters(Example, {"window": 9, "gate.distance": 1.5})
    assert from_parameters(Example, config.to_parameters(p)) == p
    assert config.flatten(config.to_parameters(p))["gate.distance"] == 1.5


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("detector: [1, 2", "not valid YAML (line 1): expected ','"),
        (
            "detector:\n  ros__parameters:\n    threshold: 3\n    threshold: 4\n",
            "not valid YAML (line 4): duplicate key 'threshold'",
        ),
        (
            "detector:\n  ros__parameters:\n\tthreshold: 3\n",
            "not valid YAML (line 3): found character",
        ),
        ("- 1\n- 2\n", "expected a mapping of node names"),
        ("detector:\n  threshold: 3\n", "detector: expected a 'ros__parameters' mapping"),
    ],
)
def test_bad_parameter_files_name_the_file(tmp_path, text, needle):
    path = write(tmp_path, "bad.yaml", text)
    with pytest.raises(ConfigError) as err:
        config.load_parameters([path], "detector")
    assert str(err.value).startswith(str(path)) and needle in str(err.value)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: no such parameter file"):
        config.load_parameters([tmp_path / "nope.yaml"], "detector")


def test_a_bad_value_is_located_in_the_file_that_set_it(tmp_path):
    shared = write(tmp_path, "a.yaml", "/**:\n  ros__parameters:\n    window: 3\n")
    own = write(tmp_path, "b.yaml", "detector:\n  ros__parameters:\n    gate: {distance: -1.0}\n")
    paths = [shared, own]
    assert config.parameter_origin(paths, "detector", "window") == shared
    assert config.parameter_origin(paths, "detector", "gate.distance") == own
    assert config.parameter_origin(paths, "detector", "nothing") is None
    with pytest.raises(ConfigError) as err:
        from_parameters(Example, config.load_parameters(paths, "detector"), "detector")
    located = config.located(err.value, paths, "detector")
    assert str(located).startswith(f"{own}: detector: gate.distance")
