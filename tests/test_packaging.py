"""Packaging (issue 2 item 1): a wheel built from a copy of the source holds the packages gpcd,
drivers and sim (every module of the tree), the default configs as ``gpcd.configs``, the console
script ``gpcd``; unpacked on its own it runs on the embedded sim default; and installed by pip
into a clean venv (issue 9) a command from each subpackage works, run outside the checkout."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from email.parser import Parser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gpcd", "drivers", "sim")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``pip wheel`` of a copy of the tree, so the build leaves nothing in the checkout."""
    base = tmp_path_factory.mktemp("pkg")
    src = base / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in (*PACKAGES, "config"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        if (ROOT / name).exists():
            shutil.copy(ROOT / name, src / name)
    out = base / "dist"
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                           "--disable-pip-version-check", "-w", str(out), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (found,) = out.glob("gpcd-*.whl")
    return found


def names(wheel: Path) -> set[str]:
    with zipfile.ZipFile(wheel) as z:
        return set(z.namelist())


def dist_info(wheel: Path, member: str) -> str:
    with zipfile.ZipFile(wheel) as z:
        (path,) = [n for n in z.namelist() if n.endswith(f".dist-info/{member}")]
        return z.read(path).decode("utf-8")


def test_every_module_of_the_three_packages_is_in_the_wheel(wheel: Path) -> None:
    """Each .py under gpcd/, drivers/, sim/ of the source (subpackages too) is shipped."""
    shipped = names(wheel)
    source = {p.relative_to(ROOT).as_posix() for pkg in PACKAGES
              for p in (ROOT / pkg).rglob("*.py") if "__pycache__" not in p.parts}
    assert {f"{pkg}/__init__.py" for pkg in PACKAGES} <= source
    assert source - shipped == set()


def test_the_configs_are_package_data(wheel: Path) -> None:
    """``config/*.yaml`` ship as ``gpcd/configs/*.yaml``, sim.yaml byte for byte."""
    shipped = names(wheel)
    assert "gpcd/configs/sim.yaml" in shipped and "gpcd/configs/__init__.py" in shipped
    for yaml_file in (ROOT / "config").glob("*.yaml"):
        assert f"gpcd/configs/{yaml_file.name}" in shipped
    with zipfile.ZipFile(wheel) as z:
        assert z.read("gpcd/configs/sim.yaml") == (ROOT / "config" / "sim.yaml").read_bytes()


def test_the_live_views_page_and_vendored_uplot_are_package_data(wheel: Path) -> None:
    """``gpcd monitor`` serves its page from the package (the rig has no internet): every file
    of gpcd/tools/monitor/static ships, byte for byte."""
    static = ROOT / "gpcd" / "tools" / "monitor" / "static"
    files = sorted(static.iterdir())
    assert {f.name for f in files} >= {"index.html", "uPlot.iife.min.js", "uPlot.LICENSE"}
    with zipfile.ZipFile(wheel) as z:
        for f in files:
            assert z.read(f"gpcd/tools/monitor/static/{f.name}") == f.read_bytes(), f.name


def test_console_script_and_metadata(wheel: Path) -> None:
    entry_points = dist_info(wheel, "entry_points.txt")
    assert "[console_scripts]" in entry_points
    assert "gpcd = gpcd.cli:run" in entry_points
    meta = Parser().parsestr(dist_info(wheel, "METADATA"))
    assert meta["Name"] == "gpcd"
    assert meta["Requires-Python"] == ">=3.10"
    requires = " ".join(meta.get_all("Requires-Dist") or []).lower()
    for dep in ("numpy", "scipy", "pyyaml", "structlog", "pytest", "matplotlib"):
        assert dep in requires
    assert {"test", "plot"} <= set(meta.get_all("Provides-Extra") or [])


def test_the_unpacked_wheel_runs_on_its_embedded_default(wheel: Path, tmp_path: Path) -> None:
    """Outside the checkout, with only the wheel's files first on the path: ``gpcd gain``."""
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site)}
    code = ("import gpcd, gpcd.cli, sys; print(gpcd.__file__, file=sys.stderr); "
            "sys.exit(gpcd.cli.main(['gain', '--json']))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip().startswith(str(site))
    assert json.loads(proc.stdout)["horizon"] == 40


def test_the_unpacked_wheel_lists_and_shows_its_configs(wheel: Path, tmp_path: Path) -> None:
    """Outside a checkout, ``gpcd config show rig`` prints the packaged rig.yaml byte for byte
    and ``gpcd --version`` is the wheel's version (issue 8 items 12 and 19)."""
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
        version = Parser().parsestr(dist_info(wheel, "METADATA"))["Version"]
    env = {**os.environ, "PYTHONPATH": str(site)}

    def gpcd(*args: str) -> subprocess.CompletedProcess[str]:
        code = "import sys, gpcd.cli; sys.exit(gpcd.cli.main(sys.argv[1:]))"
        return subprocess.run([sys.executable, "-c", code, *args], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=60)

    shown = gpcd("config", "show", "rig")
    assert shown.returncode == 0, shown.stderr
    assert shown.stdout == (ROOT / "config" / "rig.yaml").read_text("utf-8")
    listed = gpcd("config", "list")
    assert [line.split()[0] for line in listed.stdout.splitlines()] == sorted(
        p.stem for p in (ROOT / "config").glob("*.yaml"))
    assert gpcd("--version").stdout == f"gpcd {version}\n"


@pytest.fixture(scope="module")
def installed(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clean venv (no system site-packages) with the wheel and its dependencies installed as a
    user's ``pip install`` does; returns its ``bin`` folder. On this project's machine the venv
    takes 5 s and the install 11 s with pip's cache warm (21 s together beside a running
    suite), well under CI's minute, so the
    dependencies really are resolved from the wheel's metadata rather than borrowed from the
    test's interpreter."""
    venv = tmp_path_factory.mktemp("venv") / "v"
    proc = subprocess.run([sys.executable, "-m", "venv", str(venv)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    bin_dir = venv / "bin"
    proc = subprocess.run([str(bin_dir / "python"), "-m", "pip", "install", "--quiet",
                           "--disable-pip-version-check", str(wheel)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return bin_dir


def run_installed(bin_dir: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    """``argv[0]`` from the venv's ``bin``, in ``cwd`` (outside the checkout, so the checkout is
    not on ``sys.path``) and without the test's PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    return subprocess.run([str(bin_dir / argv[0]), *argv[1:]], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_the_installed_wheel_imports_every_package_from_its_venv(installed: Path,
                                                                 tmp_path: Path) -> None:
    """Each package and subpackage the commands below exercise is the venv's copy."""
    packages = ("gpcd", "gpcd.configs", "gpcd.commands", "gpcd.runtime", "gpcd.tools",
                "drivers", "sim", "sim.figures")
    code = ("import importlib, sys; "
            "print('\\n'.join(importlib.import_module(n).__file__ for n in sys.argv[1:]))")
    proc = run_installed(installed, tmp_path, "python", "-c", code, *packages)
    assert proc.returncode == 0, proc.stderr
    site = installed.parent / "lib"
    files = proc.stdout.splitlines()
    assert len(files) == len(packages)
    for name, file in zip(packages, files):
        assert Path(file).is_relative_to(site), (name, file)
        assert Path(file).as_posix().endswith(name.replace(".", "/") + "/__init__.py")


def test_the_installed_wheel_runs_a_command_from_each_subpackage(wheel: Path, installed: Path,
                                                                 tmp_path: Path) -> None:
    """A non-editable install, as users and systemd/README.md install it: ``gpcd --version`` and
    ``gpcd config show sim`` (gpcd, gpcd.configs), ``gpcd gain --json`` (gpcd.gain),
    ``gpcd simulate`` (gpcd.tools, sim, drivers), ``gpcd status`` on an empty runtime folder
    (gpcd.runtime: exit 1, no daemon) and the README figure scripts' package (sim.figures)."""
    version = Parser().parsestr(dist_info(wheel, "METADATA"))["Version"]

    def gpcd(*args: str) -> subprocess.CompletedProcess[str]:
        return run_installed(installed, tmp_path, "gpcd", *args)

    shown = gpcd("--version")
    assert (shown.returncode, shown.stdout) == (0, f"gpcd {version}\n"), shown.stderr
    shown = gpcd("config", "show", "sim")
    assert shown.returncode == 0, shown.stderr
    assert shown.stdout == (ROOT / "config" / "sim.yaml").read_text("utf-8")
    gain = gpcd("gain", "--json")
    assert gain.returncode == 0, gain.stderr
    assert json.loads(gain.stdout)["horizon"] == 40
    sim = gpcd("simulate", "--duration", "0.2", "--json")
    assert sim.returncode == 0, sim.stderr
    summary = json.loads(sim.stdout)
    assert summary["steps"] == 20 and summary["fault"] is None
    runtime = tmp_path / "run"
    runtime.mkdir()
    status = gpcd("status", "--runtime-dir", str(runtime))
    assert status.returncode == 1
    assert "no gpcd daemon is running" in status.stderr
    figures = run_installed(installed, tmp_path, "python", "-c", "import sim.figures")
    assert figures.returncode == 0, figures.stderr
