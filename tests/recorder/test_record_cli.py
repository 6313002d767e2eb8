"""``semnav record``'s refusals, before it records anything: no supervisor at ``--api``,
and an output file that exists."""

from __future__ import annotations

import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from services.cli import main
from services.foundation.stack_process import free_port


def test_record_without_a_supervisor_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    api = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    out = tmp_path / "x.mcap"
    with pytest.raises(SystemExit) as exc:
        main(["record", str(out), "--api", api, "--duration", "2"])
    assert isinstance(exc.value.code, str)
    assert exc.value.code.startswith(f"semnav: cannot reach the supervisor at {api} (")
    assert "\n" not in exc.value.code
    assert not out.exists()


def test_record_refuses_an_existing_file_before_it_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.mcap"
    out.write_bytes(b"an earlier recording")
    api = f"http://127.0.0.1:{free_port()}"
    with pytest.raises(SystemExit) as exc:
        main(["record", str(out), "--api", api, "--duration", "2"])
    # refused first: before the supervisor is asked, and before "recording ... Ctrl-C stops"
    assert exc.value.code == f"semnav: {out} exists (--overwrite replaces it)"
    assert capsys.readouterr().err == ""
    assert out.read_bytes() == b"an earlier recording"


def test_record_says_it_waits_for_a_router_and_ctrl_c_ends_the_wait(tmp_path: Path) -> None:
    # zenoh waits for a client's router inside its own code, where Ctrl-C never arrived:
    # `semnav record --connect` to a stack not up yet sat there silent and unstoppable
    out = tmp_path / "x.mcap"
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "record", str(out), "--connect", endpoint],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None
        said, _, _ = select.select([proc.stderr], [], [], 30.0)
        assert said, "it said nothing within 30 s"
        line = proc.stderr.readline()
        assert line == f"semnav record: waiting for a router at {endpoint} (Ctrl-C stops)\n"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 1
        rest = proc.stderr.read()
        assert rest == f"semnav record: stopped while waiting for a router at {endpoint}\n"
        assert not out.exists()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()  # reaps it and closes its pipe
