"""The one progress bar: shown, hidden, or shown on a terminal only; a hidden bar takes every call."""

from mpc.progress import progress_bar


def test_progress_bar_shown_hidden_and_terminal_only(capsys):
    with progress_bar(3, "runs", unit="run", enabled=True) as bar:
        bar.update(2)
        bar.set_postfix(residual="0.1")
    err = capsys.readouterr().err
    assert "runs" in err and "2/3" in err and "residual=0.1" in err
    for enabled in (False, None):  # None: only on a terminal, and pytest's stderr is not one
        bar = progress_bar(3, "runs", unit="run", enabled=enabled)
        bar.update(1)
        bar.set_postfix(residual="0.1")
        bar.close()
        assert capsys.readouterr().err == ""
