"""Progress bars (envs.progress): in place on a terminal, a few plain lines in a log."""
import io

import envs.progress as progress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def run_bar(monkeypatch, stream) -> str:
    monkeypatch.setattr("sys.stderr", stream)
    bar = progress.progress_bar(total=2000, desc="plan test", unit="cell")
    for i in range(2000):
        bar.update(1)
        bar.set_postfix(probes=i)      # a redraw each, on a terminal
    bar.close()
    return stream.getvalue()


def test_a_log_gets_a_line_at_the_start_and_one_at_the_end(monkeypatch):
    """Planted bug it catches: the bar redrawn with carriage returns into a file (thousands of lines per run)."""
    text = run_bar(monkeypatch, io.StringIO())
    lines = text.splitlines()
    assert "\r" not in text and len(lines) == 2, lines
    assert lines[-1].startswith("plan test: 100%") and "2000/2000" in lines[-1] and "probes=1999" in lines[-1]


def test_a_terminal_gets_the_bar_redrawn_in_place(monkeypatch):
    text = run_bar(monkeypatch, Terminal())
    assert text.count("\r") > 2 and "2000/2000" in text


def test_a_disabled_bar_writes_nothing(monkeypatch):
    stream = io.StringIO()
    monkeypatch.setattr("sys.stderr", stream)
    bar = progress.progress_bar(total=5, disable=True)
    bar.update(5)
    bar.close()
    assert stream.getvalue() == ""
