"""Ctrl-C at any moment of the ``semkp`` command, start-up included: status 130 and one line."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from semkp_rs.cli import sample_dataset


def _semkp() -> str:
    here = Path(sys.executable).with_name("semkp")
    found = str(here) if here.is_file() else shutil.which("semkp")
    if not found:
        pytest.skip("no semkp command installed beside this Python")
    return found


@pytest.mark.parametrize("delay", [0.05, 0.25, 0.5, 0.9])
def test_ctrl_c_while_starting_or_working_is_one_line(delay, tmp_path):
    image = sample_dataset() / "test" / "000002" / "rgb" / "000750.png"
    proc = subprocess.Popen(
        [_semkp(), "predict", str(image), "--out", str(tmp_path / "out"), "--threads", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert "Traceback" not in out + err
    if proc.returncode == 0:  # it finished before the signal: nothing to check
        return
    if proc.returncode == -signal.SIGINT:
        # Killed by the signal itself while the interpreter was already shutting down (its work
        # done): a shell reports that as 130 too, and nothing was printed.
        assert err.strip() in ("", "semkp: interrupted"), err
        return
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["semkp: interrupted"], err


def test_importing_the_package_keeps_pythons_own_handler():
    code = "import signal, semkp_rs; print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)"
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "True"
    )
