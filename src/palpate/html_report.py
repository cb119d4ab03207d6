"""One self-contained HTML report per output folder (``report.html``).

The page holds everything it shows: the figures are embedded as base64 ``data:`` URIs, the
style sheet is inline, there is no web font and no link to anything outside the file; a
Content-Security-Policy (``default-src 'none'``) makes the browser refuse any load that is
not a ``data:`` image, so the page renders the same offline, mailed or archived. The only
scripts are those of :meth:`Report.add_scripted` (a run's interactive 3-D surface map:
plotly.js inlined), each allowed by its SHA-256 hash in the policy.
Every piece of text goes through :func:`html.escape`. The file is written through a
temporary file and an atomic rename (:func:`palpate.atomic.atomic_output`).

Building a report (the API the ``run``, ``sweep``, ``compare``, ``tune`` and ``identify``
commands share)::

    from palpate.html_report import Report, Target

    report = Report("tune: paper-simulation", seed=0, command="palpate tune ...")
    report.add_meta("trials", 40)                         # one more line of the header
    report.section("Metrics").add_metrics(               # value, unit, target, pass/fail
        metrics, targets={"rms_force_error_N": Target(max=0.05)})
    report.section("Trials").add_table(["trial", "gamma", "cost"], rows)
    report.section("Figures")
    report.add_figure(fig, "cost over the trials")       # a Figure, a PNG/SVG/GIF path or bytes
    report.section("Resolved scenario").add_code(to_toml(scenario))
    report.add_text("Free text; a blank line starts a new paragraph.")
    report.write(out / "report.html")                    # atomic; returns the path

:meth:`Report.section` starts a section (an ``<h2>`` and an entry of the table of contents)
and returns the report, so the ``add_*`` calls that follow go into it. A :class:`Target`
is a bound (``min``, ``max`` or both) on a metric: the metrics table then shows it and
whether the value meets it, and the header counts the targets met.

Output folders: :func:`write_report` recognises a folder by its marker file and writes
``FOLDER/report.html``: a run folder of ``palpate run`` (``metrics.json``; metrics, figures,
the resolved scenario from ``timeseries.nc``) and a sweep folder of ``palpate sweep``
(``sweep.json``; status counts, parameters, a summary of the metrics, the runs, the summary
figures, the base scenario with the fixed overrides). Another command whose folder has its
own marker registers a builder once, and ``palpate report DIR`` then handles its folders::

    register_folder_kind("tune.json", lambda folder, command=None: build_tune_report(folder))

The two folder builders, :func:`run_report` and :func:`sweep_report`, return a
:class:`Report` that a caller may extend before writing it.
"""

from __future__ import annotations

import base64
import datetime
import hashlib
import html
import io
import json
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import palpate
from palpate.atomic import atomic_output
from palpate.errors import InputError

__all__ = [
    "FOLDER_KINDS",
    "REPORT_NAME",
    "Report",
    "Target",
    "format_value",
    "metric_unit",
    "register_folder_kind",
    "run_report",
    "sweep_report",
    "write_report",
]

REPORT_NAME = "report.html"
#: figures of a run in the order of the paper, with their captions (report.plot_all)
RUN_FIGURES = {
    "path.png": "Position tracking in the plane (paper Fig. 3 / 9)",
    "tracking.png": "Task coordinates against their references (Fig. 4 / 10)",
    "tracking_errors.png": "Task-space tracking errors (Fig. 5 / 11)",
    "force.png": "Desired, real and estimated normal force (23), and their errors (Fig. 6 / 12)",
    "normal.png": "True and estimated surface normal (24)-(26) (Fig. 7 / 13)",
    "normal_angle.png": "Angle between the estimated and the true normal",
    "normal_snapshots.png": "Estimated normal at several times (Fig. 14)",
    "stiffness_map.png": "The path coloured by the stiffness estimate k̂ (docs/soft.md)",
    "animation.gif": "Animation of the run",
}
#: summary figures of a sweep (sweep.report.plot_sweep); vs_<key>.png follow
SWEEP_FIGURES = {
    "status.png": "Runs per status",
    "histograms.png": "Histograms of the main metrics over the runs that ran",
}
#: rows of a sweep's run table shown in the page (all of them are in results.parquet)
MAX_RUN_ROWS = 200
#: failed runs whose message is shown
MAX_FAILED_ROWS = 50

_MIME = {".png": "image/png", ".svg": "image/svg+xml", ".gif": "image/gif",
         ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}
_MAGIC = ((b"\x89PNG\r\n\x1a\n", "image/png"), (b"GIF8", "image/gif"),
          (b"\xff\xd8\xff", "image/jpeg"))
#: units of the metrics of palpate.metrics whose name does not end in a unit
_UNITS = {
    "rms_velocity_estimation_error": "rad/s",  # |q̇̂ − q̇| over the (revolute) joints
    "max_torque_fraction_of_limit": "1",
    "friction_coefficient": "1",
    "final_friction_estimate": "1",  # μ̂ of the friction-aware observer
    "model_error": "1",
    "steps": "samples",
    "held_readings": "samples",
    "map_calibration": "1",  # palpate.mapping.evaluate
    "map_samples": "samples",
    "map_eval_points": "points",
}
#: unit suffixes of metric names (palpate.metrics' convention), longest first
_SUFFIXES = (("_Ns", "N s"), ("_Nm", "N m"), ("_deg", "deg"), ("_m", "m"), ("_N", "N"),
             ("_s", "s"))

_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"
_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 72em;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: 0.3em; }
h2 { font-size: 1.25em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em;
     margin-top: 1.8em; }
dl.meta { display: grid; grid-template-columns: max-content auto; gap: 0.15em 1em; }
dl.meta dt { font-weight: 600; }
dl.meta dd { margin: 0; font-family: ui-monospace, monospace; word-break: break-all; }
div.table { overflow-x: auto; margin: 0.6em 0; }
table { border-collapse: collapse; font-size: 0.92em; }
caption { caption-side: top; text-align: left; font-size: 0.9em; color: #555;
          padding-bottom: 0.2em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; vertical-align: top; }
th { background: #f2f2f2; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.pass { color: #176c1b; font-weight: 600; }
td.fail { color: #b00020; font-weight: 600; }
figure { margin: 1.2em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #555; }
pre { background: #f7f7f7; border: 1px solid #ddd; padding: 0.8em; overflow-x: auto;
      font-size: 0.85em; }
nav ol { columns: 2; }
footer { margin-top: 3em; font-size: 0.85em; color: #777; }
"""


def _e(value: Any) -> str:
    """``value`` as text, escaped for HTML content and attribute values."""
    return html.escape(str(value), quote=True)


def format_value(value: Any) -> str:
    """A metric or table value as short text (floats to 4 significant digits).

    Parameters
    ----------
    value : Any
        None, bool, number, string, list or dict (as JSON holds them).

    Returns
    -------
    str
        ``"—"`` for None; lists joined by commas; dicts as ``key: value; ...``.
    """
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return ", ".join(format_value(v) for v in value) if value else "[]"
    if isinstance(value, dict):
        return "; ".join(f"{k}: {format_value(v)}" for k, v in value.items()) or "{}"
    return str(value)


def metric_unit(name: str) -> str:
    """The unit of a metric of :mod:`palpate.metrics`, from its name.

    Parameters
    ----------
    name : str
        A metric key, e.g. ``rms_force_error_N`` or ``phase_time_s``.

    Returns
    -------
    str
        ``"N"``, ``"m"``, ``"deg"``, ``"s"``, ``"N s"``, ``"N m"``, ``"rad/s"``, ``"1"``
        (a ratio), ``"samples"``, or ``""`` when the metric has no unit (a count, a flag,
        a text).
    """
    if name in _UNITS:
        return _UNITS[name]
    for suffix, unit in _SUFFIXES:
        if name.endswith(suffix):
            return unit
    return ""


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Target:
    """A bound on a metric: the value must lie in ``[min, max]`` (either may be open).

    Attributes
    ----------
    min, max : float or None
        The bounds; at least one is given, both finite, ``min <= max``.
    """

    min: float | None = None
    max: float | None = None

    def __post_init__(self) -> None:
        bounds = [b for b in (self.min, self.max) if b is not None]
        if not bounds:
            raise InputError("Target: give min and/or max")
        if not all(_is_number(b) and math.isfinite(b) for b in bounds):
            raise InputError(f"Target: min = {self.min}, max = {self.max}: must be finite "
                             "numbers")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise InputError(f"Target: min = {self.min} must be <= max = {self.max}")

    def met(self, value: Any) -> bool:
        """True when ``value`` is a finite number within the bounds (None, NaN and
        non-numbers never meet a target)."""
        if not _is_number(value) or not math.isfinite(value):
            return False
        return ((self.min is None or value >= self.min)
                and (self.max is None or value <= self.max))

    def describe(self) -> str:
        """``"≤ 0.05"``, ``"≥ 1"`` or ``"[1, 2]"``."""
        if self.min is None:
            return f"≤ {format_value(float(self.max))}"
        if self.max is None:
            return f"≥ {format_value(float(self.min))}"
        return f"[{format_value(float(self.min))}, {format_value(float(self.max))}]"


def _image_data(figure: Any) -> tuple[str, bytes]:
    """(MIME type, bytes) of a figure: a path, raw bytes or a matplotlib figure."""
    if hasattr(figure, "savefig"):
        buf = io.BytesIO()
        figure.savefig(buf, format="png", dpi=100)
        return "image/png", buf.getvalue()
    if isinstance(figure, (bytes, bytearray)):
        data = bytes(figure)
        for magic, mime in _MAGIC:
            if data.startswith(magic):
                return mime, data
        if b"<svg" in data[:4096]:
            return "image/svg+xml", data
        raise InputError("figure: bytes that are neither PNG, GIF, JPEG nor SVG")
    path = Path(figure)
    mime = _MIME.get(path.suffix.lower())
    if mime is None:
        raise InputError(f"figure {str(path)!r}: allowed: {', '.join(_MIME)} files")
    try:
        return mime, path.read_bytes()
    except OSError as err:
        raise InputError(f"figure {str(path)!r}: cannot read ({err.strerror or err})"
                         ) from None


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"


@dataclass
class _Section:
    title: str | None
    anchor: str
    blocks: list[str] = field(default_factory=list)


class Report:
    """A self-contained HTML page: a header (title and metadata) and titled sections.

    Parameters
    ----------
    title : str
        The page title.
    version : str, optional
        The palpate version that produced the results (default: this one).
    seed : int, optional
        The seed of the results.
    command : str, optional
        The command line that produced the report.
    created : str, optional
        When (default: now, local time, ISO 8601).
    """

    def __init__(self, title: str, *, version: str | None = None, seed: int | None = None,
                 command: str | None = None, created: str | None = None) -> None:
        self.title = title
        self.meta: list[tuple[str, Any]] = [("palpate version", version or palpate.__version__)]
        if seed is not None:
            self.meta.append(("seed", seed))
        if command is not None:
            self.meta.append(("command", command))
        self.meta.append(("report written", created or _now()))
        self._sections = [_Section(None, "top")]
        self._targets = [0, 0]  # met, total
        self._script_hashes: list[str] = []  # CSP hashes of the inline scripts

    @property
    def n_figures(self) -> int:
        """Figures added so far."""
        return sum(b.startswith("<figure") for s in self._sections for b in s.blocks)

    def add_meta(self, key: str, value: Any) -> Report:
        """Add one ``key: value`` line to the header."""
        self.meta.append((key, value))
        return self

    def section(self, title: str) -> Report:
        """Start a section; the ``add_*`` calls that follow go into it."""
        anchor = f"s{len(self._sections)}-{_slug(title)}"
        self._sections.append(_Section(title, anchor))
        return self

    def _add(self, block: str) -> Report:
        self._sections[-1].blocks.append(block)
        return self

    def add_text(self, text: str) -> Report:
        """Paragraphs of plain text (a blank line separates two)."""
        paragraphs = [p.strip() for p in re.split(r"\n\s*\n", text) if p.strip()]
        return self._add("".join(f"<p>{_e(p)}</p>" for p in paragraphs))

    def add_code(self, code: str) -> Report:
        """Preformatted text (a TOML file, a log) in a ``<pre>``."""
        return self._add(f"<pre>{_e(code)}</pre>")

    def add_table(self, columns: Sequence[str], rows: Iterable[Sequence[Any]],
                  caption: str | None = None) -> Report:
        """A table; every cell goes through :func:`format_value` (numbers right-aligned).

        Parameters
        ----------
        columns : sequence of str
            Column headers.
        rows : iterable of sequences
            One sequence of cells per row, as long as ``columns``.
        caption : str, optional
            Shown above the table.
        """
        head = "".join(f"<th>{_e(c)}</th>" for c in columns)
        body = []
        for row in rows:
            cells = list(row)
            if len(cells) != len(columns):
                raise ValueError(f"table row of {len(cells)} cells for {len(columns)} columns")
            body.append("<tr>" + "".join(_cell(c) for c in cells) + "</tr>")
        cap = f"<caption>{_e(caption)}</caption>" if caption else ""
        return self._add(f"<div class=\"table\"><table>{cap}<thead><tr>{head}</tr></thead>"
                         f"<tbody>{''.join(body)}</tbody></table></div>")

    def add_metrics(self, metrics: Mapping[str, Any],
                    targets: Mapping[str, Target] | None = None) -> Report:
        """The metrics table: metric, value, unit (:func:`metric_unit`) and, when
        ``targets`` are given, the target and pass/fail of each metric that has one.

        Parameters
        ----------
        metrics : mapping
            Metric name to value (as in ``metrics.json``).
        targets : mapping of str to Target, optional
            Bounds on some metrics; a target on a metric that is absent fails.
        """
        targets = dict(targets or {})
        names = list(metrics) + [k for k in targets if k not in metrics]
        head = "<th>metric</th><th>value</th><th>unit</th>"
        if targets:
            head += "<th>target</th><th>result</th>"
        body = []
        for name in names:
            value = metrics.get(name)
            row = f"<td>{_e(name)}</td>{_cell(value)}<td>{_e(metric_unit(name))}</td>"
            target = targets.get(name)
            if target is not None:
                ok = target.met(value)
                self._targets[0] += ok
                self._targets[1] += 1
                row += (f"<td>{_e(target.describe())}</td>"
                        f"<td class=\"{'pass' if ok else 'fail'}\">{'pass' if ok else 'fail'}</td>")
            elif targets:
                row += "<td></td><td></td>"
            body.append(f"<tr>{row}</tr>")
        return self._add(f"<div class=\"table\"><table class=\"metrics\"><thead><tr>{head}"
                         f"</tr></thead><tbody>{''.join(body)}</tbody></table></div>")

    def add_figure(self, figure: Any, caption: str | None = None) -> Report:
        """An embedded figure (a base64 ``data:`` URI).

        Parameters
        ----------
        figure : path, bytes or matplotlib Figure
            A PNG, SVG, GIF or JPEG file, its bytes, or a figure (drawn as PNG at 100 dpi;
            the caller closes it).
        caption : str, optional
            Shown under the figure (and its ``alt`` text).
        """
        mime, data = _image_data(figure)
        uri = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
        alt = caption or "figure"
        cap = f"<figcaption>{_e(caption)}</figcaption>" if caption else ""
        return self._add(f"<figure><img src=\"{uri}\" alt=\"{_e(alt)}\">{cap}</figure>")

    def add_scripted(self, fragment: str, libraries: Sequence[str] = ()) -> Report:
        """An interactive block: ``libraries`` (JavaScript sources) inlined, then the
        HTML ``fragment`` with its inline scripts. Each inline script is allowed by its
        SHA-256 hash in the page's Content-Security-Policy, which still blocks every
        outside load (``default-src 'none'``; no ``'unsafe-inline'`` for scripts)."""
        blocks = [f"<script>{_script_text(lib)}</script>" for lib in libraries]
        self._add("".join(blocks) + fragment)
        for body in re.findall(r"<script[^>]*>(.*?)</script>", "".join(blocks) + fragment,
                               flags=re.S):
            digest = base64.b64encode(hashlib.sha256(body.encode("utf-8")).digest())
            tag = f"'sha256-{digest.decode('ascii')}'"
            if tag not in self._script_hashes:
                self._script_hashes.append(tag)
        return self

    def csp(self) -> str:
        """The page's Content-Security-Policy."""
        if not self._script_hashes:
            return _CSP
        return f"{_CSP}; script-src {' '.join(self._script_hashes)}"

    def to_html(self) -> str:
        """The whole page."""
        meta = list(self.meta)
        if self._targets[1]:
            meta.append(("targets met", f"{self._targets[0]} of {self._targets[1]}"))
        dl = "".join(f"<dt>{_e(k)}</dt><dd>{_e(format_value(v))}</dd>" for k, v in meta)
        titled = [s for s in self._sections if s.title is not None]
        toc = "".join(f"<li><a href=\"#{s.anchor}\">{_e(s.title)}</a></li>" for s in titled)
        parts = []
        for s in self._sections:
            heading = f"<h2>{_e(s.title)}</h2>" if s.title is not None else ""
            if heading or s.blocks:
                parts.append(f"<section id=\"{s.anchor}\">{heading}{''.join(s.blocks)}"
                             "</section>")
        version = _e(palpate.__version__)
        return (
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<meta http-equiv=\"Content-Security-Policy\" content=\"{self.csp()}\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<meta name=\"generator\" content=\"palpate {version}\">\n"
            f"<title>{_e(self.title)}</title>\n"
            "<link rel=\"icon\" href=\"data:,\">\n"  # no favicon request
            f"<style>{_STYLE}</style>\n</head>\n<body>\n"
            f"<header><h1>{_e(self.title)}</h1><dl class=\"meta\">{dl}</dl></header>\n"
            f"<nav><ol>{toc}</ol></nav>\n" + "\n".join(parts) + "\n"
            f"<footer>Written by palpate {version}; self-contained, no external resources."
            "</footer>\n</body>\n</html>\n")

    def write(self, path: str | Path) -> Path:
        """Write the page to ``path`` atomically (a temporary file, then a rename).

        Returns
        -------
        Path
            ``path``.
        """
        path = Path(path)
        text = self.to_html()  # built before the file is opened: a failure writes nothing
        with atomic_output(path) as tmp:
            tmp.write_text(text, encoding="utf-8")
        return path


def _script_text(source: str) -> str:
    """JavaScript made safe inside ``<script>``: no ``</script`` can close the element
    early (plotly.js holds none; ``<\\/`` is the same inside a JavaScript string)."""
    return re.sub(r"</(script)", r"<\\/\1", source, flags=re.I)


def _cell(value: Any) -> str:
    cls = " class=\"num\"" if _is_number(value) else ""
    return f"<td{cls}>{_e(format_value(value))}</td>"


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _mtime(path: Path) -> str:
    return (datetime.datetime.fromtimestamp(path.stat().st_mtime).astimezone()
            .isoformat(timespec="seconds"))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: not a readable JSON file ({err})") from None


def _figure_paths(folder: Path, known: Mapping[str, str]) -> list[tuple[Path, str | None]]:
    """The images in ``folder``: the ``known`` ones first in their order, then the others
    sorted by name."""
    found = {p.name: p for p in folder.iterdir()
             if p.is_file() and p.suffix.lower() in _MIME and not p.name.startswith(".")}
    ordered = [(found.pop(name), caption) for name, caption in known.items() if name in found]
    return ordered + [(found[name], None) for name in sorted(found)]


def _add_figures(report: Report, folder: Path, known: Mapping[str, str], none_text: str
                 ) -> None:
    report.section("Figures")
    figures = _figure_paths(folder, known) if folder.is_dir() else []
    for path, caption in figures:
        report.add_figure(path, caption or path.stem.replace("_", " "))
    if not figures:
        report.add_text(none_text)


def _run_scenario_json(folder: Path) -> tuple[dict | None, str]:
    """The resolved scenario of a run folder (the NetCDF attribute ``scenario_json``) and,
    when it cannot be read, why."""
    path = folder / "timeseries.nc"
    if not path.is_file():
        return None, "This folder holds no timeseries.nc, where a run stores its resolved scenario."
    try:
        import h5netcdf

        with h5netcdf.File(path, "r") as nc:
            text = nc.attrs["scenario_json"]
        return json.loads(text), ""
    except (OSError, KeyError, ValueError) as err:
        return None, f"The resolved scenario could not be read from {path.name}: {err}"


def run_report(folder: str | Path, *, command: str | None = None) -> Report:
    """The report of a ``palpate run`` output folder.

    Parameters
    ----------
    folder : str or path
        Holds ``metrics.json``, the figures and ``timeseries.nc``.
    command : str, optional
        The command line that writes the report.

    Returns
    -------
    Report
        Header (scenario, status, plant, robot, surface, seed, version), metrics, figures,
        resolved scenario (TOML) and the folder's files.
    """
    from palpate.scenarios import to_toml

    folder = Path(folder)
    metrics = _read_json(folder / "metrics.json")
    if not isinstance(metrics, dict):
        raise InputError(f"{folder / 'metrics.json'}: not the metrics of a palpate run")
    raw, why = _run_scenario_json(folder)
    name = raw.get("name") if raw else None
    report = Report(f"palpate run: {name or folder.name}",
                    version=metrics.get("palpate_version"), seed=metrics.get("seed"),
                    command=command)
    for key, label in (("message", "status"), ("plant", "plant"), ("robot", "robot"),
                       ("surface", "surface")):
        if key in metrics:
            report.add_meta(label, metrics[key])
    if raw and raw.get("description"):
        report.add_meta("description", raw["description"])
    report.add_meta("run written", _mtime(folder / "metrics.json"))
    report.add_meta("folder", folder.resolve())
    report.section("Metrics").add_metrics(metrics)
    _add_figures(report, folder, RUN_FIGURES, "This run has no figures (palpate run "
                 "--no-figures).")
    _add_map_view(report, folder)
    report.section("Resolved scenario")
    if raw is None:
        report.add_text(why)
    else:
        report.add_code(to_toml(raw))
    _add_files(report, folder)
    return report


def _add_map_view(report: Report, folder: Path) -> None:
    """The interactive 3-D view of the folder's surface map (palpate.mapping), if any."""
    from palpate.mapping.plots import plotly_library, plotly_view

    fragment = plotly_view(folder)
    if fragment is not None:
        report.section("Surface map (3-D)")
        report.add_scripted(fragment, [plotly_library()])


def _add_files(report: Report, folder: Path) -> None:
    files = sorted(p for p in folder.iterdir()
                   if p.is_file() and not p.name.startswith(".") and p.name != REPORT_NAME)
    report.section("Files").add_table(["file", "size [bytes]"],
                                      [(p.name, p.stat().st_size) for p in files])


def _parameter_rows(spec) -> list[tuple[str, str, str]]:
    rows = []
    for p in spec.parameters:
        settings = p.model_dump(exclude={"key", "distribution"})
        rows.append((p.key, p.distribution, format_value(settings)))
    return rows


def _metric_summary(records: Sequence[dict[str, Any]], metrics: Sequence[str]
                    ) -> list[tuple[Any, ...]]:
    """Per metric: unit, runs with a finite value, median, min, max."""
    import numpy as np

    rows = []
    for m in metrics:
        values = [r["metrics"].get(m) for r in records]
        finite = np.array([v for v in values if _is_number(v) and math.isfinite(v)], float)
        if finite.size:
            rows.append((m, metric_unit(m), int(finite.size), float(np.median(finite)),
                         float(finite.min()), float(finite.max())))
    return rows


def sweep_report(folder: str | Path, *, command: str | None = None) -> Report:
    """The report of a ``palpate sweep`` output folder.

    Parameters
    ----------
    folder : str or path
        Holds ``sweep.json``, ``runs/``, ``summary.json`` and ``figures/``.
    command : str, optional
        The command line that writes the report.

    Returns
    -------
    Report
        Header (sweep, base, runs, seed, version, backend and throughput of the last
        invocation), the status counts, the parameters and fixed overrides, a summary of
        the main metrics (median, min, max), the runs (the first :data:`MAX_RUN_ROWS`), the
        failed runs' messages, the summary figures and the base scenario with the fixed
        overrides (TOML).
    """
    from pydantic import ValidationError

    from palpate.scenarios import to_toml
    from palpate.status import Outcome
    from palpate.sweep.report import MAIN_METRICS, count_statuses
    from palpate.sweep.spec import SweepSpec, resolved_base
    from palpate.sweep.store import read_records

    folder = Path(folder)
    manifest = _read_json(folder / "sweep.json")
    try:
        spec = SweepSpec.model_validate(manifest["spec"])
        base, n_runs = str(manifest["base"]), int(manifest["n_runs"])
    except (TypeError, KeyError, ValueError, ValidationError) as err:
        raise InputError(f"{folder / 'sweep.json'}: not the manifest of a palpate sweep "
                         f"({_one_line(err)})") from None
    records = read_records(folder, n_runs)
    counts = count_statuses(records)
    report = Report(f"palpate sweep: {spec.name}", version=manifest.get("palpate_version"),
                    seed=spec.seed, command=command)
    if spec.description:
        report.add_meta("description", spec.description)
    report.add_meta("base scenario", base)
    report.add_meta("runs", f"{len(records)} recorded of {n_runs} ({spec.samples} per grid "
                    f"point, {spec.n_grid_points} grid points)")
    summary_path = folder / "summary.json"
    if summary_path.is_file():
        s = _read_json(summary_path)
        report.add_meta("last invocation", f"{s.get('executed')} runs executed on "
                        f"{s.get('backend')} ({s.get('workers')} workers), "
                        f"{format_value(s.get('runs_per_s'))} runs/s, start-up "
                        f"{format_value(s.get('startup_s'))} s")
    report.add_meta("folder", folder.resolve())

    report.section("Status").add_table(["status", "runs"], list(counts.items()))
    report.section("Parameters")
    if spec.parameters:
        report.add_table(["key", "distribution", "settings"], _parameter_rows(spec))
    else:
        report.add_text("No parameters: every run is the base scenario with its own seed.")
    if spec.overrides:
        report.add_table(["fixed override", "value"], list(spec.overrides.items()))
    ran = [r for r in records if r["status"] != Outcome.FAILED]
    summary = _metric_summary(ran, MAIN_METRICS)
    report.section("Summary of the metrics")
    if summary:
        report.add_table(["metric", "unit", "runs", "median", "min", "max"], summary,
                         caption="over the runs that ran (ok and stopped early)")
    else:
        report.add_text("No run has a finite value of the main metrics.")
    _add_run_table(report, spec, records, MAIN_METRICS, n_runs)
    failed = [r for r in records if r["status"] == Outcome.FAILED]
    if failed:
        report.section("Failed runs").add_table(
            ["run", "message"], [(r["run_id"], r["message"]) for r in failed[:MAX_FAILED_ROWS]],
            caption=f"{min(len(failed), MAX_FAILED_ROWS)} of {len(failed)} failed runs")
    _add_figures(report, folder / "figures", SWEEP_FIGURES,
                 "This sweep has no summary figures (palpate sweep --no-figures).")
    report.section("Resolved base scenario")
    try:
        report.add_text("The base scenario with the fixed overrides; every run then sets its "
                        "parameters and its own seed.")
        report.add_code(to_toml(resolved_base(spec, base)))
    except InputError as err:
        report.add_text(f"The base scenario could not be loaded: {_one_line(err)}")
    return report


def _add_run_table(report: Report, spec, records: Sequence[dict[str, Any]],
                   metrics: Sequence[str], n_runs: int) -> None:
    keys = [p.key for p in spec.parameters]
    shown = [m for m in metrics if any(m in r["metrics"] for r in records)]
    rows = [[r["run_id"], r["status"], *(r["parameters"].get(k) for k in keys),
             *(r["metrics"].get(m) for m in shown)] for r in records[:MAX_RUN_ROWS]]
    caption = (f"the first {len(rows)} of {len(records)} recorded runs (all of them: "
               "results.parquet)" if len(records) > MAX_RUN_ROWS
               else f"{len(records)} recorded runs of {n_runs}")
    report.section("Runs").add_table(["run", "status", *keys, *shown], rows, caption=caption)


def _one_line(err: Any) -> str:
    return " ".join(str(err).split())


Builder = Callable[..., Report]
#: (marker file, builder) per kind of output folder, tried in order by write_report
FOLDER_KINDS: list[tuple[str, Builder]] = [("sweep.json", sweep_report),
                                           ("metrics.json", run_report)]


def register_folder_kind(marker: str, builder: Builder) -> None:
    """Let :func:`write_report` (``palpate report DIR``) handle another kind of folder.

    Parameters
    ----------
    marker : str
        A file that only that kind of folder holds (e.g. ``"tune.json"``).
    builder : callable
        ``builder(folder, command=None) -> Report``. Tried before the kinds registered
        earlier.
    """
    FOLDER_KINDS.insert(0, (marker, builder))


def write_report(folder: str | Path, *, command: str | None = None) -> Path:
    """Write ``FOLDER/report.html`` for a palpate output folder.

    Parameters
    ----------
    folder : str or path
        A run folder (``metrics.json``), a sweep folder (``sweep.json``) or a folder of a
        kind added with :func:`register_folder_kind`.
    command : str, optional
        The command line, shown in the header.

    Returns
    -------
    Path
        The report.

    Raises
    ------
    InputError
        ``folder`` is missing, is not a directory or is not a palpate output folder.
    """
    folder = Path(folder)
    if not folder.exists():
        raise InputError(f"report: {str(folder)!r} does not exist")
    if not folder.is_dir():
        raise InputError(f"report: {str(folder)!r} is not a directory")
    for marker, builder in FOLDER_KINDS:
        if (folder / marker).is_file():
            return builder(folder, command=command).write(folder / REPORT_NAME)
    markers = ", ".join(m for m, _ in FOLDER_KINDS)
    raise InputError(f"report: {str(folder)!r} is not a palpate output folder (it holds none "
                     f"of {markers})")
