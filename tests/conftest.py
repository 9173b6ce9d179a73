"""Shared fixtures (config files in a temporary directory, the CLI run in-process) and the
markers of the suite, assigned here in one place so a test file need not know them:

``timing``
    measures real time percentiles against the machine: meaningful on a quiet machine only.
``integration``
    starts a process (the daemon's CLI, the emulator across processes, sweeps with pools, a pip
    build or install, systemd-analyze). A test that starts one without the marker fails, so the
    fast suite, ``python -m pytest -m "not timing and not integration"``, stays in-process.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from gpcd.cli import main

EVERY_TEST = frozenset({"*"})
"""In the tables below: every test of the module."""

TIMING: dict[str, frozenset[str]] = {
    "test_timing.py": EVERY_TEST,
    "test_monitor_timing.py": EVERY_TEST,
    "test_bench.py": frozenset({"test_a_real_bench_reports_progress_on_stderr_and_json_on_stdout"}),
}
"""Test module → the tests (function names, parameters aside) that measure time percentiles."""

INTEGRATION: dict[str, frozenset[str]] = {
    "test_daemon_cli.py": EVERY_TEST,
    "test_packaging.py": EVERY_TEST,
    "test_timing.py": frozenset({"test_daemon_holds_1khz_with_every_cycle_in_telemetry"}),
    "test_bench.py": frozenset({"test_a_real_bench_reports_progress_on_stderr_and_json_on_stdout"}),
    "test_cli.py": frozenset({
        "test_a_reader_gone_away_ends_quietly",
        "test_config_show_prints_the_packaged_file_outside_a_checkout",
        "test_control_commands_import_no_numerics_sim_or_drivers",
        "test_help_lists_every_command_and_imports_none",
        "test_python_m_gpcd_runs_on_the_packaged_default",
        "test_version_prints_the_distributions",
        "test_zero_on_a_can_rig_imports_python_can_but_no_numerics",
        "test_zero_on_the_sim_config_imports_no_numerics",
    }),
    "test_commissioning.py": frozenset({
        "test_jog_against_gpcd_emulate_across_processes",
        "test_probe_into_a_closed_pipe_ends_quietly",
        "test_probe_reads_the_sensors_and_leaves_the_motor_alone",
    }),
    "test_config.py": frozenset({
        "test_refusal_as_a_process",
        "test_the_config_imports_no_driver",
        "test_the_daemon_writes_a_relative_telemetry_path_beside_its_config",
    }),
    "test_control_socket.py": frozenset({
        "test_a_socket_we_cannot_reach_is_permission_denied_not_no_daemon",
        "test_peer_credentials_decide",
    }),
    "test_control_commands.py": frozenset({
        "test_a_3000_deep_request_to_the_daemon_is_answered_and_no_fault",
        "test_a_refused_operator_is_told_permission_denied",
        "test_arm_reset_and_stop_are_idempotent_and_say_what_happened",
        "test_exit_statuses_without_a_daemon",
        "test_idle_connections_do_not_lock_an_operator_out_of_a_daemon",
        "test_runtime_dir_stops_a_daemon_whose_config_has_since_broken",
        "test_status_is_3_in_a_fault_and_stop_says_it_ended_there",
        "test_zero_refuses_beside_a_running_daemon_and_acts_after_a_kill",
    }),
    "test_emulator.py": frozenset({
        "test_daemon_holds_the_emulated_can_drive_across_processes",
        "test_daemon_holds_the_emulated_pendulum_across_processes",
        "test_emulate_refuses_a_missing_folder_and_prints_json",
    }),
    "test_monitor_browser.py": EVERY_TEST,
    "test_monitor_daemon.py": EVERY_TEST,
    "test_monitor_timing.py": EVERY_TEST,
    "test_logs.py": frozenset({
        "test_a_librarys_stderr_under_journald_is_an_error_line",
        "test_not_on_the_journal_no_prefix",
        "test_start_with_its_stdout_closed_balances_on_and_exits_0",
        "test_the_detached_log_rotates",
        "test_under_journald_every_line_carries_its_priority",
    }),
    "test_plot.py": frozenset({"test_the_output_format_is_checked_before_matplotlib_loads"}),
    "test_rt.py": frozenset({
        "test_granted_settings_apply_to_the_loop_thread_only_and_are_released",
    }),
    "test_safefile.py": frozenset({
        "test_start_detach_refuses_a_linked_log",
        "test_start_refuses_another_users_state_folder_as_root",
    }),
    "test_simulate.py": frozenset({"test_memory_does_not_grow_with_the_duration"}),
    "test_sweep.py": frozenset({
        "test_a_killed_sweep_leaves_no_worker",
        "test_a_signal_ends_the_workers_and_writes_the_finished_points",
        "test_a_sweep_reproduces_exactly_from_its_seed_whatever_the_executor",
        "test_sweep_command_on_a_dask_scheduler",  # dask's first cluster in a process runs one
        "test_sweep_command_writes_csv_json_and_png",
        "test_the_dask_executor_on_a_local_cluster",
        "test_the_edge_command_bisects_a_real_run_per_row",
        "test_the_summary_and_the_paper_controller_at_the_static_bound",
    }),
    "test_systemd_unit.py": frozenset({
        "test_every_system_call_of_the_daemon_passes_the_filter",
        "test_security_exposure_is_at_most_2",
        "test_sysusers_snippet_creates_the_service_user",
        "test_the_daemon_runs_under_memory_deny_write_execute",
        "test_the_daemon_runs_with_proc_subset_pid",
        "test_the_score_is_earned_by_the_hardening",
        "test_verify_reports_nothing",
        "test_verify_would_report_a_mistake",
    }),
}
"""Test module → the tests that start a process (measured: audit events, see below)."""

MARKERS = {"timing": TIMING, "integration": INTEGRATION}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark each collected test from the tables; a listed module or test that no longer exists
    (renamed or moved) is an error, so the tables cannot go stale silently."""
    here = Path(__file__).parent
    for marker, table in MARKERS.items():
        gone = sorted(name for name in table if not (here / name).is_file())
        if gone:
            raise pytest.UsageError(f"tests/conftest.py: {marker} lists {gone}, not in tests/")
    for item in items:
        if not isinstance(item, pytest.Function):
            continue
        for marker, table in MARKERS.items():
            names = table.get(item.path.name)
            if names is None:
                continue
            missing = sorted(n for n in names - EVERY_TEST if not hasattr(item.module, n))
            if missing:
                raise pytest.UsageError(f"tests/conftest.py: {marker} lists {missing}, which "
                                        f"{item.path.name} does not define")
            if names == EVERY_TEST or item.originalname in names:
                item.add_marker(marker)


PROCESS_EVENTS = frozenset({"subprocess.Popen", "os.fork", "os.forkpty", "os.posix_spawn",
                            "os.exec", "os.spawn", "os.system"})
"""Audit events that start a process (multiprocessing's forkserver raises none)."""

_started: list[str] = []
"""The process-starting events of the running test, while one runs in this process."""
_watching = [False]


def _audit(event: str, args: tuple[object, ...]) -> None:
    if _watching[0] and event in PROCESS_EVENTS:
        _started.append(event)


sys.addaudithook(_audit)


@pytest.fixture(autouse=True)
def _integration_starts_the_processes(request: pytest.FixtureRequest) -> Iterator[None]:
    """Fail a test that starts a process without the ``integration`` marker (from setup of its
    function-scoped fixtures to their teardown)."""
    _started.clear()
    _watching[0] = True
    yield
    _watching[0] = False
    if _started and request.node.get_closest_marker("integration") is None:
        pytest.fail(f"{request.node.nodeid} starts a process ({', '.join(sorted(set(_started)))})"
                    ": add it to INTEGRATION in tests/conftest.py", pytrace=False)


@dataclass(frozen=True)
class CliResult:
    """What ``gpcd.cli.main`` returned and printed."""

    status: int
    out: str
    err: str


@pytest.fixture
def write_config(tmp_path: Path) -> Callable[[str, str], Path]:
    """Write YAML text to ``tmp_path / name`` and return the path."""

    def write(text: str, name: str = "gpcd.yaml") -> Path:
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return write


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Callable[[Sequence[str]], CliResult]:
    """Run ``gpcd ARGS`` in this process and capture its exit status, stdout and stderr."""

    def run(args: Sequence[str]) -> CliResult:
        capsys.readouterr()
        status = main([str(a) for a in args])
        captured = capsys.readouterr()
        return CliResult(status, captured.out, captured.err)

    return run
