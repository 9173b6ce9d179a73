"""gpcd.tools.runs: the one telemetry CSV reader of plot, calibrate and the tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpcd.configreader import ConfigError
from gpcd.tools.runs import read_run


def test_columns_by_name_numbers_and_the_state_as_words(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    path.write_text("cycle,t,theta1,state\n0,0,0.5,idle\n1,0.01,-0.25,running\n")
    run = read_run(path, ("t", "state"))
    np.testing.assert_array_equal(run["t"], [0.0, 0.01])
    np.testing.assert_array_equal(run["theta1"], [0.5, -0.25])
    assert run["t"].dtype == float
    assert list(run["state"] == "running") == [False, True]


@pytest.mark.parametrize(("content", "words"), [
    (None, "no such file"),
    (b"t,u\n", "no rows"),
    (b"t,theta1\n0,1\n", "no column 'u' in the header"),
    (b"t,theta1,u\n0,1,2\n0,1\n", "line 3 has 2 cells, the header 3"),
    (b"t,theta1,u\n0,1,2\n0,one,2\n", "line 3, column 'theta1': 'one' is not a number"),
    (b"\xff\n", "not ASCII text"),
])
def test_refusals_are_one_line_naming_the_file(tmp_path: Path, content: bytes | None,
                                               words: str) -> None:
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ConfigError) as info:
        read_run(path, ("t", "u"))
    message = str(info.value)
    assert message.startswith(f"{path}: ") and words in message and "\n" not in message
