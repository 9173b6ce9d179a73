"""gpcd.configreader.Section: each typed getter's bounds and refusals, the dotted names of nested
sections, and the refusal of keys no reader asked for."""

from __future__ import annotations

import math
from typing import Any

import pytest
import yaml

from gpcd.configreader import ConfigError, Section, load_yaml


def section(data: Any, prefix: str = "top") -> Section:
    return Section("f.yaml", prefix, data)


def refused(call: Any, key: str, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        call()
    assert info.value.source == "f.yaml"
    assert info.value.key == key
    assert words in info.value.reason


def test_error_text() -> None:
    assert str(ConfigError("f.yaml", "a.b", "bad")) == "f.yaml: a.b: bad"
    assert str(ConfigError("f.yaml", "", "no such file")) == "f.yaml: no such file"
    assert isinstance(ConfigError("f", "k", "r"), ValueError)


def test_absent_keys_give_defaults_and_none_is_empty() -> None:
    s = section(None)
    assert s.number("x", 1.5) == 1.5
    assert s.integer("n", 3) == 3
    assert s.boolean("b", True) is True
    assert s.string("s", "v") == "v"
    assert s.optional_number("o") is None and s.optional_integer("i") is None
    assert s.optional_string("p") is None
    s.finish()


def test_number_bounds() -> None:
    s = section({"x": 2, "y": 0.5})
    assert s.number("x", 0.0, minval=2, maxval=2) == 2.0
    assert isinstance(s.number("x", 0.0), float)
    refused(lambda: s.number("x", 0.0, above=2), "top.x", "> 2")
    refused(lambda: s.number("x", 0.0, below=2), "top.x", "< 2")
    refused(lambda: s.number("x", 0.0, minval=2.5), "top.x", ">= 2.5")
    refused(lambda: s.number("y", 0.0, maxval=0.25), "top.y", "<= 0.25")


@pytest.mark.parametrize("value", ["1", True, None, [1], math.nan, -math.inf])
def test_number_refuses_non_numbers(value: Any) -> None:
    refused(lambda: section({"x": value}).number("x", 0.0), "top.x", "finite number")


def test_integer() -> None:
    s = section({"n": 5, "f": 5.0, "b": False})
    assert s.integer("n", 0, minval=5, maxval=5) == 5
    refused(lambda: s.integer("n", 0, minval=6), "top.n", ">= 6")
    refused(lambda: s.integer("n", 0, maxval=4), "top.n", "<= 4")
    refused(lambda: s.integer("f", 0), "top.f", "integer")
    refused(lambda: s.integer("b", 0), "top.b", "integer")


def test_boolean_string_choice_sign() -> None:
    s = section({"b": 1, "s": 3, "c": "maybe", "sign": -1, "bad": 2, "t": True})
    refused(lambda: s.boolean("b", False), "top.b", "true or false")
    refused(lambda: s.string("s", ""), "top.s", "string")
    refused(lambda: s.choice("c", "yes", ("yes", "no")), "top.c", "one of yes, no")
    assert s.sign("sign") == -1
    refused(lambda: s.sign("bad"), "top.bad", "1 or -1")
    refused(lambda: s.sign("t"), "top.t", "1 or -1")


def test_numbers() -> None:
    s = section({"w": [1, 2.5, 0], "short": [1], "neg": [1, -1, 1], "text": "1 2 3"})
    assert s.numbers("w", (), lengths=(3, 4), minval=0.0) == (1.0, 2.5, 0.0)
    refused(lambda: s.numbers("short", (), lengths=(3, 4)), "top.short", "3 or 4 numbers")
    refused(lambda: s.numbers("neg", (), lengths=(3,), minval=0.0), "top.neg", ">= 0")
    refused(lambda: s.numbers("text", (), lengths=(3,)), "top.text", "3 numbers")
    assert section({}).numbers("w", (1.0, 1.0, 1.0), lengths=(3,)) == (1.0, 1.0, 1.0)


def test_nested_sections_have_dotted_names() -> None:
    s = section({"runtime": {"telemetry": {"keep": -1}}}, prefix="")
    inner = s.section("runtime").section("telemetry")
    assert inner.prefix == "runtime.telemetry"
    refused(lambda: inner.integer("keep", 5, minval=0), "runtime.telemetry.keep", ">= 0")
    refused(lambda: section({"sub": [1]}).section("sub"), "top.sub", "mapping, not list")
    refused(lambda: section("text", prefix=""), "(top level)", "mapping, not str")


def test_finish_names_the_first_unread_key() -> None:
    s = section({"a": 1, "typo": 2, "other": 3})
    s.integer("a", 0)
    refused(s.finish, "top.typo", "unknown key")
    t = section({"a": 1})
    t.integer("a", 0)
    t.finish()


def test_non_string_keys_are_refused() -> None:
    refused(lambda: section({1: "x"}), "top.1", "strings")


@pytest.mark.parametrize(("text", "value"), [
    ("1e-3", 0.001), ("2.5e3", 2500.0), ("-4E+2", -400.0), ("1.0e-3", 0.001), ("10", 10),
    (".5", 0.5), ("1_000", 1000),
])
def test_load_yaml_reads_exponent_floats(text: str, value: float) -> None:
    """YAML 1.1 (PyYAML) would read 1e-3 as a string; the config loader reads a number."""
    got = load_yaml(f"x: {text}\n")["x"]
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("text", ["1e", "e3", "1.2.3e4", "'1e-3'"])
def test_load_yaml_leaves_other_text_alone(text: str) -> None:
    assert isinstance(load_yaml(f"x: {text}\n")["x"], str)


def test_load_yaml_refuses_a_key_written_twice() -> None:
    """PyYAML keeps the last of two equal keys; the config loader names the second one's line."""
    with pytest.raises(yaml.YAMLError) as info:
        load_yaml("plant:\n  m1: 1\n  m2: 2\n  m1: 3\n")
    assert "duplicate key 'm1'" in str(info.value)
    assert info.value.problem_mark.line + 1 == 4  # type: ignore[attr-defined]
    assert load_yaml("a: &x {m1: 1}\nb:\n  <<: *x\n  m2: 2\n")["b"] == {"m1": 1, "m2": 2}
    assert load_yaml("a: {m1: 1}\nb: {m1: 2}\n") == {"a": {"m1": 1}, "b": {"m1": 2}}


def test_config_error_pickles_whole() -> None:
    """A ConfigError raised in a worker process (gpcd sweep) comes back with its three parts."""
    import pickle

    back = pickle.loads(pickle.dumps(ConfigError("f.yaml", "controller.horizon", "too short")))
    assert isinstance(back, ConfigError)
    assert (back.source, back.key, back.reason) == ("f.yaml", "controller.horizon", "too short")
    assert str(back) == "f.yaml: controller.horizon: too short"


def test_an_integer_too_large_for_a_float_is_refused_not_a_traceback() -> None:
    huge = int("9" * 401)
    s = Section("f.yaml", "plant", {"m1": huge, "w": [1, 1, huge]})
    with pytest.raises(ConfigError, match="plant.m1: must be a finite number"):
        s.number("m1", 1.0)
    with pytest.raises(ConfigError, match="plant.w: must be a list of 3 numbers"):
        s.numbers("w", (1.0, 1.0, 1.0), lengths=(3,))


def test_a_huge_value_is_cut_before_it_is_formatted() -> None:
    """The message of a refused value is short, and quick even for a value whose repr would
    be gigabytes (a list that holds itself nine levels deep, as an alias bomb builds)."""
    import time

    value: list[Any] = ["lol"] * 9
    for _ in range(9):
        value = [value] * 9  # 9¹⁰ strings if formatted whole
    start = time.perf_counter()
    with pytest.raises(ConfigError) as info:
        Section("f.yaml", "", {"m1": value}).number("m1", 1.0)
    assert time.perf_counter() - start < 0.1
    assert len(info.value.reason) < 80 and info.value.reason.startswith("must be a finite")
    with pytest.raises(ConfigError) as info:
        Section("f.yaml", "", {"k": "x" * 10**7}).choice("k", "a", ("a", "b"))
    assert len(str(info.value)) < 120


@pytest.mark.parametrize(("text", "words"), [
    ("a: &a [1, 2]\nb: [*a, *a]\n", None),
    ("x: [" + ",".join(["1"] * 10_001) + "]\n", "more than 10000 values"),
    ("a: &a [" + ",".join(["1"] * 999) + "]\nb: [" + ",".join(["*a"] * 10) + "]\n",
     "more than 10000 values"),
    ("x: " + "[" * 33 + "]" * 33 + "\n", "nested deeper than 32 levels"),
    ("x: " + "[" * 31 + "]" * 31 + "\n", None),
    ("x: " + "1" * 31 + "\n", "an integer of more than 30"),
    ("x: " + "1" * 30 + "\n", None),
])
def test_load_yaml_bounds(text: str, words: str | None) -> None:
    """Values are counted with aliases expanded, as they arrive; depth and integer length too."""
    from gpcd.configreader import YamlLimit

    if words is None:
        load_yaml(text)
        return
    with pytest.raises(YamlLimit) as info:
        load_yaml(text)
    assert words in str(info.value.problem)
