"""``gpcd identify RUN.csv [RUN2.csv …] [--config C] [--json] [--write-config OUT.yaml]``: the
plant of the rig that recorded the runs (:mod:`gpcd.tools.identify`): m̄l, I and i2 with their
95 % intervals and the share of θ1's and θ̇2's variance the identified model explains.

``--write-config`` writes ``--config``'s document (the packaged default without one) with its
``plant`` replaced by the identified lumped values: a YAML dump, comments gone, checked by
loading it back before it is written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

from gpcd.cli import add_common, config_of, print_json
from gpcd.config import DEFAULT_CONFIG, parse
from gpcd.configreader import load_yaml
from gpcd.errors import EXIT_OK, UsageError
from gpcd.tools.identify import identified_config, identify


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("identify", help="identify the plant (ml, I, i2) from runs' telemetry",
                       description="Fit eq (1)'s lumped plant to telemetry CSVs of running "
                       "rows (record them with controller.excitation on).")
    add_common(p)
    p.add_argument("runs", nargs="+", metavar="RUN.csv", help="telemetry CSVs (daemon or "
                   "gpcd simulate --out)")
    p.add_argument("--write-config", metavar="OUT.yaml",
                   help="write the config with plant replaced by the identified values")
    p.set_defaults(func=main)


def _source_document(path: str | None) -> object:
    if path is None:
        from importlib import resources

        return load_yaml(resources.files("gpcd.configs").joinpath(DEFAULT_CONFIG)
                         .read_text("utf-8"))
    return load_yaml(Path(path).read_text("utf-8"))


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    if args.write_config is not None and not Path(args.write_config).resolve().parent.is_dir():
        raise UsageError(f"--write-config {args.write_config}: no folder "
                         f"{Path(args.write_config).parent}")  # before the fit, not after it
    result = identify(args.runs, config)
    if args.write_config is not None:
        text = yaml.safe_dump(identified_config(_source_document(args.config), result.plant),
                              sort_keys=False)
        out = Path(args.write_config)
        parse(text, str(out), out.parent)  # what is written loads
        try:
            out.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
    if args.json:
        print_json(result.to_json())
        return EXIT_OK
    p = result.plant
    for name, label, value, unit in (("mass_length", "ml", p.ml, "kg m"),
                                     ("inertia", "I", p.inertia, "kg m^2"),
                                     ("wheel_inertia", "i2", p.i2, "kg m^2")):
        lo, hi = result.ci95[name]
        print(f"{label:<3} {name:<14} {value:.6g} {unit:<7} 95 % [{lo:.6g}, {hi:.6g}] "
              f"(±{50 * (hi - lo) / value:.2g} %)")
    fit = result.fit_percent
    print(f"fit  theta1 {fit['theta1']:.1f} %, theta2_dot {fit['theta2_dot']:.1f} % of the "
          f"variance explained; {result.samples} rows; inclinometer lag {1e3 * result.lag_s:.1f}"
          f" ms, offset {result.offset_rad * 57.29577951308232:+.3f} deg")
    if args.write_config is not None:
        print(f"wrote {args.write_config}")
    return EXIT_OK

