"""sim/figures/recovery_table.py: its overlays, which variant applies to which law, and the
chatter at rest; the edges themselves are gpcd.tools.edge's (tests/test_sweep.py)."""

from __future__ import annotations

from gpcd.config import parse
from sim.figures import recovery_table as rt


def test_overlays_merge_mapping_by_mapping() -> None:
    base = {"sim": {"sensors": "ideal", "seed": 3}, "motor": {"sign": 1}}
    out = rt.merged(base, {"sim": {"sensors": "realistic"}, "safety": {"max_tilt_deg": 30}})
    assert out == {"sim": {"sensors": "realistic", "seed": 3}, "motor": {"sign": 1},
                   "safety": {"max_tilt_deg": 30}}
    assert base["sim"]["sensors"] == "ideal"  # not changed


def test_the_wheel_limit_variant_applies_to_cgpc_only() -> None:
    """gpc and lqr get the fault variant, not the constraint only cgpc has; the texts parse
    with each overlay applied."""
    cases = rt.table_cases([rt.Law("gpc", "config/sim.yaml"), rt.Law("lqr", "config/lqr.yaml")])
    names = {(law.name, sensors, v.name) for law, sensors, v, _ in cases}
    assert len(cases) == 8 and not any("wheel limit" in n for _, _, n in names)
    for law, sensors, variant, text in cases:
        c = parse(text, "t")
        assert c.sim.sensors == sensors and c.controller.kind == law.name
        assert c.safety.max_wheel_speed_rad_s == (450 if "450" in variant.name else 1500)
        assert "constraints" not in text
    cgpc = rt.table_cases([rt.Law("cgpc", "config/cgpc.yaml")])
    assert [v.name for _, s, v, _ in cgpc if s == "ideal"] == [v.name for v in rt.VARIANTS]
    by_name = {v.name: text for _, s, v, text in cgpc if s == "ideal"}
    limited = parse(by_name["wheel limit 400 rad/s, fault 450"], "t")
    assert limited.controller.constraints.wheel_speed_rad_s == 400
    assert limited.safety.max_wheel_speed_rad_s == 450
    assert "realistic" in cgpc[-1][3]


def test_chatter_at_rest_is_zero_with_ideal_sensors_and_not_with_realistic() -> None:
    law = rt.Law("gpc", "config/sim.yaml")
    ideal = rt.chatter_rms_nm(rt.config_text(law, "ideal", rt.VARIANTS[0]), "t", 1.0, 3.0)
    real = rt.chatter_rms_nm(rt.config_text(law, "realistic", rt.VARIANTS[0]), "t", 1.0, 3.0)
    assert ideal == 0.0 and 0.005 < real < 0.1
