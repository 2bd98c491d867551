"""companion.outputs: a summary file that cannot be written is said before the run, and a write
that fails at the end leaves the summary on stderr."""

from __future__ import annotations

import pytest

from companion.cli import main as companion_main
from companion.errors import ConfigError
from companion.outputs import check_output_file, write_or_say
from simbridge.cli import main as simbridge_main


def test_check_output_file_names_what_is_wrong(tmp_path):
    (tmp_path / "afile").write_text("")
    assert check_output_file(tmp_path / "s.json", "--summary-json") == tmp_path / "s.json"
    with pytest.raises(ConfigError, match=r"--summary-json .*afile is a file, not a folder"):
        check_output_file(tmp_path / "afile" / "s.json", "--summary-json")
    with pytest.raises(ConfigError, match=r"folder .*nowhere does not exist"):
        check_output_file(tmp_path / "nowhere" / "s.json", "--summary-json")
    with pytest.raises(ConfigError, match="is a folder, not a file"):
        check_output_file(tmp_path, "--summary-json")
    assert not (tmp_path / "s.json").exists()  # nothing created


def test_check_output_file_refuses_what_it_may_not_write(tmp_path, monkeypatch):
    """os.access stands in for a read-only folder or file (root may write anywhere, so a
    chmod would not refuse it where the suite runs as root)."""
    import companion.outputs as outputs

    monkeypatch.setattr(outputs.os, "access", lambda path, mode: False)
    with pytest.raises(ConfigError, match=r"its folder .* is not writable"):
        check_output_file(tmp_path / "s.json", "--summary-json")
    (tmp_path / "old.json").write_text("{}")
    with pytest.raises(ConfigError, match=r"old.json: the file is not writable"):
        check_output_file(tmp_path / "old.json", "--summary-json")


def test_a_failed_write_puts_the_summary_on_stderr(tmp_path, capsys):
    gone = tmp_path / "gone" / "s.json"  # its folder does not exist: the write fails
    assert write_or_say(gone, '{"steps": 3}', "--summary-json", "companion") is False
    err = capsys.readouterr().err
    assert "--summary-json" in err and "cannot write" in err and '{"steps": 3}' in err


@pytest.mark.parametrize("main", [companion_main, simbridge_main])
def test_both_commands_refuse_an_unwritable_summary_before_running(tmp_path, capsys, main):
    (tmp_path / "afile").write_text("")
    bad = str(tmp_path / "afile" / "s.json")
    if main is companion_main:
        argv = ["--summary-json", bad, "--no-log", "--udp", "127.0.0.1:0"]
    else:
        argv = ["run", "--summary-json", bad, "--no-log"]
    assert main(argv) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
