"""One progress interface (harness.progress) and logging for messages: bars, console, and their callers."""

import io
import logging

import numpy as np
import pytest

from harness.fit.inversion import closed_form_model, invert
from harness.progress import NO_PROGRESS, Progress, TqdmProgress, console, terminal_progress
from harness.render.backend import InProcessBackend


class Recorder:
    """A Progress that records its calls."""

    def __init__(self):
        self.calls = []

    def start(self, total, label):
        self.calls.append(("start", total, label))

    def advance(self, n=1):
        self.calls.append(("advance", n))

    def close(self):
        self.calls.append(("close",))

    def advanced(self) -> int:
        return sum(c[1] for c in self.calls if c[0] == "advance")

    def kinds(self) -> list[str]:
        return [c[0] for c in self.calls]


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_no_progress_and_the_recorder_satisfy_the_protocol():
    assert isinstance(NO_PROGRESS, Progress) and isinstance(TqdmProgress(io.StringIO()), Progress)
    assert isinstance(Recorder(), Progress)
    assert not isinstance(lambda done, total: None, Progress)  # the old callbacks do not pass for one
    NO_PROGRESS.start(3, "x")
    NO_PROGRESS.advance(2)
    NO_PROGRESS.close()


def test_tqdm_bar_counts_one_task_at_a_time():
    out = io.StringIO()
    bar = TqdmProgress(out, mininterval=0, leave=True)
    bar.advance()  # no open task: ignored
    bar.start(4, "renders")
    bar.advance(3)
    bar.advance()
    bar.start(2, "slabs")  # ends "renders" first
    bar.advance(2)
    bar.close()
    bar.close()
    text = out.getvalue()
    assert "renders" in text and "4/4" in text and "slabs" in text and "2/2" in text
    assert "5/4" not in text and "0/2" in text


def test_bar_only_on_a_terminal():
    assert terminal_progress(io.StringIO()) is NO_PROGRESS
    assert isinstance(terminal_progress(Terminal()), TqdmProgress)


def test_console_shows_harness_info_on_the_current_stderr_and_cleans_up(capsys):
    log = logging.getLogger("harness.fit.example")
    logger = logging.getLogger("harness")
    handlers, level = list(logger.handlers), logger.level
    for _ in range(2):  # entered twice, as tests calling main() do: no stacked handlers
        with console():
            log.debug("hidden")
            log.info("grid of %d renders", 12)
            log.warning("table out of range")
    err = capsys.readouterr().err
    assert err.splitlines() == ["grid of 12 renders", "warning: table out of range"] * 2
    assert logger.handlers == handlers and logger.level == level
    log.info("after")
    assert "after" not in capsys.readouterr().err


def test_console_lines_go_above_an_open_bar():
    out = Terminal()
    bar = TqdmProgress(out, mininterval=0)
    with console(stream=out):
        bar.start(2, "leaves")
        bar.advance()
        logging.getLogger("harness.loop.example").info("leaf-1: added nothing")
        bar.close()
    lines = [line.strip("\r") for line in out.getvalue().replace("\r", "\n").splitlines()]
    assert "leaf-1: added nothing" in lines


@pytest.mark.parametrize("slots", [1, 3])
def test_backend_map_advances_once_per_task(slots):
    recorder = Recorder()
    assert InProcessBackend(slots).map(abs, [-1, 2, -3, 4, -5], progress=recorder) == [1, 2, 3, 4, 5]
    assert recorder.calls == [("advance", 1)] * 5  # the caller starts and closes


def test_invert_counts_every_problem_once_and_closes():
    recorder = Recorder()
    r, t = np.array([0.05, np.nan, 0.45, 0.03]), np.array([0.02, 0.3, 0.45, 0.04])
    fit = invert(r, t, "physical", model=closed_form_model, progress=recorder)
    assert recorder.calls[0] == ("start", 3, "fit 3 targets") and recorder.calls[-1] == ("close",)
    assert recorder.kinds().count("start") == 1 and recorder.kinds().count("close") == 1
    assert recorder.advanced() == 3 == int((fit.status != "skipped").sum())
    # and on max-iterations: every unfinished problem is counted on the last batch
    recorder = Recorder()
    invert([0.05, 0.03], [0.02, 0.04], "physical", model=closed_form_model, max_iterations=1, progress=recorder)
    assert recorder.advanced() == 2


def test_invert_closes_its_task_when_the_model_fails():
    recorder = Recorder()

    def broken(params):
        raise RuntimeError("renderer died")

    with pytest.raises(RuntimeError, match="renderer died"):
        invert([0.05], [0.02], model=broken, progress=recorder)
    assert recorder.kinds() == ["start", "close"]


def test_invert_logs_each_batch_at_debug(caplog):
    with caplog.at_level(logging.DEBUG, logger="harness.fit.inversion"):
        fit = invert([0.05], [0.02], "physical", model=closed_form_model)
    batches = [r for r in caplog.records if r.getMessage().startswith("iteration ")]
    assert len(batches) == fit.forward_calls and all(r.levelno == logging.DEBUG for r in batches)


@pytest.mark.requires_povray
def test_the_cli_draws_no_bar_into_captured_stderr(tmp_path, capsys):
    from harness.cli import main

    params = tmp_path / "leaves.csv"
    params.write_text("sigma_a,sigma_s,g\n1,2,0\n")
    assert main(["forward", str(params), "--results", str(tmp_path / "r"), "--cache", str(tmp_path / "c")]) == 0
    captured = capsys.readouterr()
    assert "\r" not in captured.err and "renders" not in captured.err
    assert "wrote" in captured.out


@pytest.mark.slow  # about 15 s: twelve orders of two slabs, rendered
@pytest.mark.requires_povray
def test_successive_orders_count_each_slab_once(tmp_path, caplog):
    from harness.model.params import LeafParams
    from harness.render.cache import RenderCache
    from harness.render.multiple_scattering import successive_orders

    recorder = Recorder()
    with caplog.at_level(logging.DEBUG, logger="harness.render.multiple_scattering"):
        result = successive_orders(LeafParams([0.5, 1.0], [1.0, 2.0], [0.0, 0.0]), cache=RenderCache(tmp_path),
                                   progress=recorder)
    assert recorder.calls[0] == ("start", 2, "slabs (successive orders)") and recorder.calls[-1] == ("close",)
    assert recorder.advanced() == 2
    checks = [r.getMessage() for r in caplog.records if r.getMessage().startswith("order ")]
    assert checks and checks[-1] == f"order {int(result.orders.max())}: 0 of 2 slabs iterating"
