"""``semnav record``'s refusals, before it records anything: no supervisor at ``--api``,
and an output file that exists."""

from __future__ import annotations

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
