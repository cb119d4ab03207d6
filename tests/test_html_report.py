"""The self-contained HTML report (``report.html``): its content without a browser, then the
page opened in a real headless Chromium (Debian's ``chromium`` and ``chromium-driver``,
driven by Selenium with both paths given, so nothing is downloaded).

The browser tests skip when Chromium, its driver or Selenium is missing, except when the
environment variable ``CI`` is set: there they fail, so CI really runs them.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import shutil
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from palpate import cli
from palpate.errors import InputError
from palpate.html_report import (
    MAX_RUN_ROWS,
    REPORT_NAME,
    Report,
    Target,
    format_value,
    metric_unit,
    write_report,
)
from palpate.scenarios import load_scenario, to_toml, validate
from palpate.scenarios.schema import Scenario

HOSTILE = "<script>alert('x')</script> & \"quoted\" </pre>"
SHORT_RUN = ["--set", "task.duration=1.0", "--set", "settle_time_s=0.5"]


# ---------------------------------------------------------------------------------------
# helpers: what a page holds


class _Page(HTMLParser):
    """Tags, their attributes, and the text of every <pre>, <title> and table cell."""

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.pre: list[str] = []
        self.title = ""
        self.rows: list[list[str]] = []
        self._open: str | None = None
        self._buf: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag == "tr":
            self.rows.append([])
        if tag in ("pre", "title", "td", "th"):
            self._open, self._buf = tag, []

    def handle_endtag(self, tag):
        if tag != self._open:
            return
        text = "".join(self._buf)
        if tag == "pre":
            self.pre.append(text)
        elif tag == "title":
            self.title = text
        else:
            self.rows[-1].append(text)
        self._open = None

    def handle_data(self, data):
        if self._open:
            self._buf.append(data)

    def images(self) -> list[str]:
        return [a["src"] for t, a in self.tags if t == "img"]

    def row(self, first: str) -> list[str]:
        (found,) = [r for r in self.rows if r and r[0] == first]
        return found


def _png(path: Path, width: int, height: int) -> Path:
    """A small PNG of the given size (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(width / 50, height / 50), dpi=50)
    ax.plot([0, 1], [0, width / height])
    fig.savefig(path, dpi=50)
    plt.close(fig)
    return path


def _png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _scenario() -> Scenario:
    return load_scenario("paper-simulation", [f"description={json.dumps(HOSTILE)}"])


@pytest.fixture
def run_dir(tmp_path) -> Path:
    """A synthetic run folder: metrics.json, three figures (two known, one other) and a
    timeseries.nc holding only the resolved scenario attribute (no closed loop runs)."""
    import h5netcdf

    out = tmp_path / "run"
    out.mkdir()
    metrics = {"status": "stopped", "message": HOSTILE, "rms_force_error_N": 0.0403,
               "rms_position_error_m": 2.19e-4, "lost_contact": False, "stop_reason": None,
               "max_abs_torque_Nm": [7.17, 5.34], "phase_time_s": {"contact": 25.0},
               "steps": 25000, "seed": 0, "palpate_version": "0.1.0", "plant": "rigid"}
    (out / "metrics.json").write_text(json.dumps(metrics))
    _png(out / "force.png", 300, 200)
    _png(out / "path.png", 200, 200)
    _png(out / "extra_plot.png", 150, 100)
    with h5netcdf.File(out / "timeseries.nc", "w") as nc:
        nc.attrs["scenario_json"] = _scenario().model_dump_json()
    return out


@pytest.fixture
def sweep_dir(tmp_path) -> Path:
    """A synthetic sweep folder: sweep.json, six records (one failed) and the figures."""
    from palpate.sweep.plan import manifest
    from palpate.sweep.report import plot_sweep
    from palpate.sweep.spec import load_sweep

    spec, base = load_sweep({
        "name": "syn", "base": "paper-simulation", "samples": 3, "seed": 5,
        "overrides": {"task.duration": 0.5, "settle_time_s": 0.1},
        "parameters": [{"key": "controller.gamma", "distribution": "grid",
                        "values": [0.3, 0.5]}]})
    out = tmp_path / "sweep"
    (out / "runs").mkdir(parents=True)
    (out / "sweep.json").write_text(json.dumps(manifest(spec, base)))
    rng = np.random.default_rng(0)
    records = []
    for i in range(6):
        gamma = [0.3, 0.5][i // 3]
        if i == 4:
            rec = {"status": "failed", "message": f"InputError: {HOSTILE}", "metrics": {}}
        else:
            rec = {"status": "ok", "message": "ok", "metrics": {
                "rms_force_error_N": float(rng.uniform(0.01, 0.1)),
                "min_contact_force_N": float(rng.uniform(1, 2))}}
        rec.update(run_id=i, seed=100 + i, parameters={"controller.gamma": gamma})
        records.append(rec)
        (out / "runs" / f"{i:06d}.json").write_text(json.dumps(rec))
    plot_sweep(records, spec, out / "figures")
    return out


# ---------------------------------------------------------------------------------------
# content, without a browser


def test_run_report_embeds_every_figure_once_and_known_ones_in_paper_order(run_dir):
    page = _Page(write_report(run_dir).read_text())
    srcs = page.images()
    assert len(srcs) == 3
    embedded = [base64.b64decode(s.removeprefix("data:image/png;base64,")) for s in srcs]
    # the paper's figures first (path before force), then the others by name
    names = ["path.png", "force.png", "extra_plot.png"]
    assert embedded == [(run_dir / n).read_bytes() for n in names]
    assert [_png_size(d) for d in embedded] == [(200, 200), (300, 200), (150, 100)]


def test_run_report_holds_the_metrics_with_units_version_seed_and_the_scenario(run_dir):
    page = _Page(write_report(run_dir, command="palpate report x").read_text())
    assert page.title == "palpate run: paper-simulation"
    assert page.row("rms_force_error_N") == ["rms_force_error_N", "0.0403", "N"]
    assert page.row("rms_position_error_m") == ["rms_position_error_m", "0.000219", "m"]
    assert page.row("max_abs_torque_Nm") == ["max_abs_torque_Nm", "7.17, 5.34", "N m"]
    assert page.row("phase_time_s") == ["phase_time_s", "contact: 25", "s"]
    assert page.row("stop_reason") == ["stop_reason", "—", ""]
    text = write_report(run_dir, command="palpate report x").read_text()
    for label, value in (("palpate version", "0.1.0"), ("seed", "0"),
                         ("command", "palpate report x")):
        assert f"<dt>{label}</dt><dd>{value}</dd>" in text
    # the <pre> is the resolved scenario: it reads back to the very same scenario
    (toml_text,) = page.pre
    assert validate(tomllib.loads(toml_text)) == _scenario()


def test_every_text_is_escaped_and_nothing_is_loaded_from_outside(run_dir, sweep_dir):
    for folder in (run_dir, sweep_dir):
        text = write_report(folder).read_text()
        assert "<script" not in text.lower()
        assert html.escape(HOSTILE) in text  # the failed message / description, escaped
        page = _Page(text)
        links = [v for _, a in page.tags for k, v in a.items() if k in ("src", "href")]
        assert links and all(v.startswith(("data:", "#")) for v in links)
        (csp,) = [a["content"] for t, a in page.tags
                  if t == "meta" and a.get("http-equiv") == "Content-Security-Policy"]
        assert csp.startswith("default-src 'none'")
    # a hostile title and table cell
    text = Report(HOSTILE).add_table(["a"], [[HOSTILE]]).to_html()
    assert "<script" not in text and f"<title>{html.escape(HOSTILE)}</title>" in text


def test_sweep_report_summarises_the_records(sweep_dir):
    page = _Page(write_report(sweep_dir).read_text())
    assert page.title == "palpate sweep: syn"
    assert page.row("ok")[1] == "5" and page.row("failed")[1] == "1"
    assert page.row("controller.gamma") == ["controller.gamma", "grid", "values: 0.3, 0.5"]
    records = [json.loads(p.read_text()) for p in sorted((sweep_dir / "runs").iterdir())]
    values = [r["metrics"]["rms_force_error_N"] for r in records if r["metrics"]]
    _, unit, n, median, lo, hi = page.row("rms_force_error_N")
    assert (unit, int(n)) == ("N", 5)
    assert [float(v) for v in (median, lo, hi)] == pytest.approx(
        [np.median(values), min(values), max(values)], rel=1e-3)
    # one row per run in the runs table, the failed one with its (escaped) message
    run_rows = [r for r in page.rows if r and r[0].isdigit() and len(r) > 2]
    assert [r[:3] for r in run_rows] == [[str(i), "failed" if i == 4 else "ok",
                                          "0.3" if i < 3 else "0.5"] for i in range(6)]
    assert ["4", f"InputError: {HOSTILE}"] in page.rows  # the failed runs' table
    figures = sorted((sweep_dir / "figures").glob("*.png"))
    assert len(page.images()) == len(figures) >= 3
    # the base scenario with the fixed overrides
    (toml_text,) = page.pre
    sc = validate(tomllib.loads(toml_text))
    assert (sc.task.duration, sc.settle_time_s) == (0.5, 0.1)


def test_sweep_run_table_is_capped(sweep_dir):
    from palpate.sweep.store import read_records

    records = read_records(sweep_dir)
    for i in range(6, MAX_RUN_ROWS + 10):
        rec = dict(records[0], run_id=i)
        (sweep_dir / "runs" / f"{i:06d}.json").write_text(json.dumps(rec))
    manifest = json.loads((sweep_dir / "sweep.json").read_text())
    manifest["n_runs"] = MAX_RUN_ROWS + 10
    (sweep_dir / "sweep.json").write_text(json.dumps(manifest))
    text = write_report(sweep_dir).read_text()
    assert f"the first {MAX_RUN_ROWS} of {MAX_RUN_ROWS + 10} recorded runs" in text


def test_targets_pass_and_fail_and_are_counted():
    report = Report("t").add_metrics(
        {"rms_force_error_N": 0.04, "min_contact_force_N": 1.9, "lost_contact": False,
         "final_normal_angle_error_deg": float("nan")},
        targets={"rms_force_error_N": Target(max=0.05), "min_contact_force_N": Target(min=2.0),
                 "final_normal_angle_error_deg": Target(max=1.0),
                 "absent_N": Target(min=0.0, max=1.0)})
    page = _Page(report.to_html())
    assert page.row("rms_force_error_N")[3:] == ["≤ 0.05", "pass"]
    assert page.row("min_contact_force_N")[3:] == ["≥ 2", "fail"]
    assert page.row("final_normal_angle_error_deg")[3:] == ["≤ 1", "fail"]  # NaN fails
    assert page.row("absent_N") == ["absent_N", "—", "N", "[0, 1]", "fail"]
    assert page.row("lost_contact")[3:] == ["", ""]
    assert "<dt>targets met</dt><dd>1 of 4</dd>" in report.to_html()
    for bad in ({}, {"min": 2.0, "max": 1.0}, {"max": float("inf")}):
        with pytest.raises(InputError, match="Target"):
            Target(**bad)


def test_figures_from_a_matplotlib_figure_and_bytes_and_bad_figures():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [1, 0])
    svg = b'<svg xmlns="http://www.w3.org/2000/svg" width="4" height="3"></svg>'
    report = Report("t").section("Figures").add_figure(fig, "a").add_figure(svg, "b")
    plt.close(fig)
    srcs = _Page(report.to_html()).images()
    assert report.n_figures == 2
    assert _png_size(base64.b64decode(srcs[0].split(",", 1)[1])) == (300, 200)
    assert base64.b64decode(srcs[1].removeprefix("data:image/svg+xml;base64,")) == svg
    with pytest.raises(InputError, match="allowed"):
        Report("t").add_figure("figure.pdf")
    with pytest.raises(InputError, match="cannot read"):
        Report("t").add_figure("missing.png")
    with pytest.raises(InputError, match="neither PNG"):
        Report("t").add_figure(b"not an image")


def test_write_is_atomic(run_dir, monkeypatch):
    target = run_dir / REPORT_NAME
    target.write_text("the previous report")
    real = Path.write_text

    def half_then_fail(self, text, *args, **kwargs):
        real(self, text[: len(text) // 2], *args, **kwargs)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Path, "write_text", half_then_fail)
    with pytest.raises(OSError, match="No space"):
        write_report(run_dir)
    monkeypatch.undo()
    assert target.read_text() == "the previous report"
    assert not [p for p in run_dir.iterdir() if p.name.startswith(".")]
    assert write_report(run_dir) == target and target.read_text().startswith("<!DOCTYPE html>")


def test_a_folder_that_is_not_a_palpate_output_is_an_input_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file").write_text("x")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "metrics.json").write_text("{not json")
    (tmp_path / "badsweep").mkdir()
    (tmp_path / "badsweep" / "sweep.json").write_text('{"spec": {}}')
    cases = {"missing": "does not exist", "file": "is not a directory",
             "empty": "is not a palpate output folder", "bad": "not a readable JSON file",
             "badsweep": "not the manifest of a palpate sweep"}
    for name, message in cases.items():
        with pytest.raises(InputError, match=message):
            write_report(tmp_path / name)
        assert cli.main(["report", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("palpate: error: report") or "palpate: error:" in err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "empty" / REPORT_NAME).exists()


def test_run_report_without_figures_or_time_series(run_dir):
    for p in run_dir.glob("*.png"):
        p.unlink()
    (run_dir / "timeseries.nc").unlink()
    text = write_report(run_dir).read_text()
    assert "<img" not in text and "--no-figures" in text
    assert "holds no timeseries.nc" in text


def test_format_value_and_metric_units():
    assert [format_value(v) for v in (None, True, 0.000123456, 12, [1.0, 2.5], {"a": 1.0}, [])
            ] == ["—", "true", "0.0001235", "12", "1, 2.5", "a: 1", "[]"]
    units = {"rms_force_error_N": "N", "impact_impulse_Ns": "N s", "max_abs_torque_Nm": "N m",
             "max_normal_angle_error_deg": "deg", "rms_position_error_m": "m",
             "wall_time_s": "s", "rms_velocity_estimation_error": "rad/s",
             "max_torque_fraction_of_limit": "1", "lost_contact": "", "steps": "samples"}
    assert {k: metric_unit(k) for k in units} == units


def test_to_toml_round_trips_every_builtin_scenario():
    from palpate.scenarios import builtin_names

    for name in builtin_names():
        sc = load_scenario(name)
        assert validate(tomllib.loads(to_toml(sc))) == sc
        assert to_toml(sc.model_dump(mode="json")) == to_toml(sc)


# ---------------------------------------------------------------------------------------
# the commands: palpate run --report, palpate sweep --report, palpate report DIR


@pytest.fixture(scope="module")
def real_run(tmp_path_factory) -> Path:
    """``palpate run paper-simulation --report`` on a 1 s run."""
    out = tmp_path_factory.mktemp("html") / "run"
    assert cli.main(["run", "paper-simulation", "--out", str(out), *SHORT_RUN,
                     "--report"]) == 0
    return out


@pytest.fixture(scope="module")
def real_sweep(tmp_path_factory) -> Path:
    """``palpate sweep FILE --report`` on two 0.2 s runs."""
    import tomli_w

    tmp = tmp_path_factory.mktemp("html")
    file = tmp / "tiny.toml"
    file.write_text(tomli_w.dumps({
        "name": "tiny", "base": "paper-simulation", "samples": 2, "seed": 3,
        "overrides": {"task.duration": 0.2, "settle_time_s": 0.05},
        "parameters": [{"key": "controller.kFi", "distribution": "uniform",
                        "low": 1.8, "high": 2.2}]}))
    out = tmp / "sweep"
    assert cli.main(["sweep", str(file), "--out", str(out), "--workers", "1",
                     "--report"]) == 0
    return out


def test_palpate_run_report_writes_the_report_of_the_run(real_run, capsys):
    text = (real_run / REPORT_NAME).read_text()
    page = _Page(text)
    metrics = json.loads((real_run / "metrics.json").read_text())
    assert page.row("rms_force_error_N")[1] == format_value(metrics["rms_force_error_N"])
    figures = sorted(real_run.glob("*.png"))
    assert len(figures) == 7 and len(page.images()) == 7
    assert "<dd>palpate run paper-simulation --out " in text
    sc = validate(tomllib.loads(page.pre[0]))
    assert (sc.name, sc.task.duration, sc.settle_time_s) == ("paper-simulation", 1.0, 0.5)
    # palpate report DIR rewrites it from the folder alone, with the same content
    assert cli.main(["report", str(real_run)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {real_run / REPORT_NAME}"
    again = _Page((real_run / REPORT_NAME).read_text())
    assert again.rows == page.rows and again.images() == page.images()


def test_palpate_sweep_report_writes_the_report_of_the_sweep(real_sweep):
    page = _Page((real_sweep / REPORT_NAME).read_text())
    assert page.title == "palpate sweep: tiny"
    assert page.row("ok")[1] == "2"
    assert len(page.images()) == len(list((real_sweep / "figures").glob("*.png"))) >= 3


# ---------------------------------------------------------------------------------------
# in a real headless browser


def _chrome_paths() -> tuple[str, str]:
    """Chromium and its driver from the system's packages; skip (fail on CI) without."""
    browser = shutil.which("chromium") or "/usr/bin/chromium"
    driver = shutil.which("chromedriver") or "/usr/bin/chromedriver"
    missing = [p for p in (browser, driver) if not Path(p).is_file()]
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("the selenium package")
    if missing:
        why = (f"browser test needs {', '.join(missing)} (apt-get install chromium "
               "chromium-driver; pip install selenium)")
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return browser, driver


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """Headless Chromium driven by Selenium; the paths are given, Selenium Manager stays
    offline, and the profile is fresh."""
    chromium, chromedriver = _chrome_paths()
    mp = pytest.MonkeyPatch()
    mp.setenv("SE_OFFLINE", "true")  # Selenium Manager must never download a browser
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--window-size=1200,900",
                f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(chromedriver), options=options)
    yield driver
    driver.quit()
    mp.undo()


def _open(driver, path: Path) -> dict:
    """Load a page; its title, images (complete, natural size), visible text and the
    console's SEVERE entries."""
    driver.get_log("browser")  # drop what an earlier page logged
    driver.get(path.resolve().as_uri())
    images = driver.execute_script(
        "return [...document.images].map(i => [i.complete, i.naturalWidth, i.naturalHeight])")
    body = driver.execute_script("return document.body.innerText")
    severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    return {"title": driver.title, "images": images, "text": body, "severe": severe}


def test_run_report_renders_in_a_browser(browser, real_run):
    seen = _open(browser, real_run / REPORT_NAME)
    assert seen["title"] == "palpate run: paper-simulation"
    assert seen["severe"] == []
    # every figure loaded, at the size of its PNG file
    sizes = [_png_size(p.read_bytes()) for p in
             [real_run / n for n in ("path.png", "tracking.png", "tracking_errors.png",
                                     "force.png", "normal.png", "normal_angle.png",
                                     "normal_snapshots.png")]]
    assert seen["images"] == [[True, w, h] for w, h in sizes]
    rows = browser.execute_script(
        "return [...document.querySelectorAll('table.metrics tbody tr')]"
        ".map(r => [...r.cells].map(c => c.innerText))")
    metrics = json.loads((real_run / "metrics.json").read_text())
    assert len(rows) == len(metrics)
    assert ["rms_force_error_N", format_value(metrics["rms_force_error_N"]), "N"] in rows
    assert 'name = "paper-simulation"' in seen["text"]  # the scenario's <pre> rendered


def test_sweep_report_renders_in_a_browser(browser, real_sweep):
    seen = _open(browser, real_sweep / REPORT_NAME)
    assert seen["title"] == "palpate sweep: tiny"
    assert seen["severe"] == []
    n = len(list((real_sweep / "figures").glob("*.png")))
    assert len(seen["images"]) == n and all(c and w > 0 and h > 0 for c, w, h in
                                            seen["images"])
    assert re.search(r"Summary of the metrics", seen["text"])


def test_the_browser_checks_catch_a_broken_figure_and_an_outside_load(browser, tmp_path):
    # controls: a figure whose bytes do not decode, and an image from outside the file
    # (refused by the page's Content-Security-Policy before any request, with a console
    # error): the checks above would see both
    report = Report("control").add_figure(b"\x89PNG\r\n\x1a\n" + b"\x00" * 32, "broken")
    page = report.write(tmp_path / "broken.html")
    seen = _open(browser, page)
    assert seen["images"] == [[True, 0, 0]]
    outside = tmp_path / "outside.html"
    outside.write_text(report.to_html().replace(
        "<figure>", '<figure><img src="https://palpate.invalid/x.png" alt="x">', 1))
    seen = _open(browser, outside)
    assert [[True, 0, 0], [True, 0, 0]] == seen["images"]
    assert any("palpate.invalid" in e["message"] and "Content Security Policy" in e["message"]
               for e in seen["severe"])


def _resources(driver) -> list[str]:
    """The URLs the page requested (the Resource Timing entries)."""
    return driver.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)")


def test_the_surface_map_view_renders_with_plotly_inlined_and_nothing_loaded(browser,
                                                                             tmp_path):
    from palpate.html_report import run_report
    from test_mapping import map_folder_of

    folder = map_folder_of(tmp_path)
    report = run_report(folder)
    page = report.write(folder / REPORT_NAME)
    text = page.read_text()
    script_src = report.csp().split("script-src", 1)[1]
    assert script_src.split() and all(t.startswith("'sha256-") for t in script_src.split())
    assert f'content="{report.csp()}"' in text
    assert "<script src" not in text  # plotly.js is inlined, not linked
    seen = _open(browser, page)
    assert seen["severe"] == []
    assert _resources(browser) == []  # no request at all, inside the file or out
    # plotly drew the 3-D scene: its WebGL canvas and the two traces
    drawn = browser.execute_script(
        "const d = document.getElementById('map-3d');"
        "return [d.querySelectorAll('canvas').length, d.data.length, d.data[1].type]")
    assert drawn[0] >= 1 and drawn[1:] == [2, "mesh3d"]
    # control: a script the policy does not hash is refused, with a console error
    other = tmp_path / "unhashed.html"
    other.write_text(text.replace("</body>", "<script>document.title='ran'</script>"
                                  "<script src=\"https://palpate.invalid/x.js\"></script>"
                                  "</body>"))
    seen = _open(browser, other)
    assert seen["title"] != "ran"
    messages = " ".join(e["message"] for e in seen["severe"])
    assert "Content Security Policy" in messages and "palpate.invalid" in messages
