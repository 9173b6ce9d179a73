"""``plant`` in either form (Table 1's keys or the lumped m̄l, I, i2), never both, and
``sim.plant``: the plant the simulator runs while the gain is designed on ``plant`` (issue 10)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from drivers.base import DriverContext
from drivers.registry import build_all
from gpcd.config import Config, parse
from gpcd.configreader import ConfigError
from gpcd.gain import gain_for
from gpcd.model import LumpedPlant, PlantParams, discrete_model
from gpcd.runtime.clock import VirtualClock

Cli = Callable[[list[Any]], Any]


def test_lumped_keys_give_a_lumped_plant_and_the_same_model_as_table_1() -> None:
    p = PlantParams()
    c = parse(f"plant: {{mass_length: {p.ml!r}, inertia: {p.inertia!r}, "
              f"wheel_inertia: {p.i2!r}}}\n", "<t>")
    assert c.plant == LumpedPlant(ml=p.ml, inertia=p.inertia, i2=p.i2, g=p.g) == p.lumped()
    for a, b in zip(discrete_model(c.plant, 0.01), discrete_model(p, 0.01)):
        assert (a == b).all()


def test_an_absent_lumped_key_keeps_table_1s_lumped_value() -> None:
    c = parse("plant: {inertia: 0.06, g: 9.8}\n", "<t>")
    assert c.plant == LumpedPlant(inertia=0.06, g=9.8)
    assert c.plant.ml == PlantParams().ml and c.plant.i2 == PlantParams().i2


@pytest.mark.parametrize("text, key", [
    ("plant: {mass_length: 0.3, m1: 3.0}\n", "plant.m1"),
    ("plant: {wheel_inertia: 0.001, i2: 0.001}\n", "plant.i2"),
    ("sim: {plant: {inertia: 0.05, l2: 0.05}}\n", "sim.plant.l2"),
])
def test_both_forms_are_refused_naming_the_key(text: str, key: str) -> None:
    with pytest.raises(ConfigError, match=rf"{key}: .*do not mix"):
        parse(text, "<t>")


@pytest.mark.parametrize("text, key", [
    ("plant: {mass_length: 0}\n", "plant.mass_length"),
    ("plant: {inertia: -1}\n", "plant.inertia"),
    ("sim: {plant: {wheel_inertia: .inf}}\n", "sim.plant.wheel_inertia"),
    ("sim: {plant: {mass: 1}}\n", "sim.plant.mass"),
])
def test_lumped_values_are_bounded(text: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        parse(text, "<t>")


def test_the_cli_refuses_both_forms_with_exit_2(cli: Cli,
                                                write_config: Callable[..., Any]) -> None:
    path = write_config("plant: {inertia: 0.05, m2: 3.0}\n")
    r = cli(["simulate", "--config", path, "--duration", "0.1"])
    assert r.status == 2 and r.out == ""
    assert len(r.err.strip().splitlines()) == 1 and "plant.m2" in r.err


def test_sim_plant_defaults_to_the_design_plant() -> None:
    c = Config()
    assert c.sim.plant is None and c.sim_plant is c.plant


def test_the_sim_runs_sim_plant_and_the_gain_is_designed_on_plant() -> None:
    design = "plant: {mass_length: 0.35, inertia: 0.055, wheel_inertia: 0.0005}\n"
    with_sim = parse(design + "sim: {sensors: ideal, inertia_error: 0.1, "
                     "plant: {m1: 4.0, i2: 0.0006}}\n", "<t>")
    alone = parse(design, "<t>")
    assert gain_for(with_sim).K == gain_for(alone).K  # the gain ignores sim.plant
    rig = build_all(DriverContext.from_config(with_sim, VirtualClock())).inclinometer.truth
    truth = PlantParams(m1=4.0, i2=0.0006)
    assert rig.inertia == pytest.approx(truth.inertia * 1.1, rel=1e-15)  # type: ignore[union-attr]
    assert (rig.ml, rig.i2) == (truth.ml, truth.i2)  # type: ignore[union-attr]
    design_rig = build_all(DriverContext.from_config(alone, VirtualClock())).inclinometer.truth
    assert design_rig.ml == 0.35  # type: ignore[union-attr]


def test_a_different_sim_plant_changes_the_simulated_run(cli: Cli,
                                                         write_config: Callable[..., Any]) -> None:
    same = write_config("sim: {initial_tilt_deg: 5}\n", "same.yaml")
    other = write_config("sim: {initial_tilt_deg: 5, plant: {mass_length: 0.33}}\n", "o.yaml")
    a = cli(["simulate", "--config", same, "--duration", "1", "--json"])
    b = cli(["simulate", "--config", other, "--duration", "1", "--json"])
    assert a.status == b.status == 0 and a.out != b.out
