"""What identification leaves in DIR (SPEC §14): model.xml and calibration.toml (the
fitted values in, everything else as it was) and the toolbox's report.html, made to
work offline.  All or nothing: written beside DIR, then moved in."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

import mujoco

from server.identify.fit import Fitted
from server.identify.params import PARAMS, IdentifyError, apply_to_spec
from server.plant.calibration import Calibration

FILES = ("model.xml", "calibration.toml", "report.html", "result.json")


def fitted_model(model_path: Path, cal: Calibration, values: dict[str, float]) -> str:
    spec = mujoco.MjSpec.from_file(str(model_path))
    model_side = {
        n: v for n, v in values.items() if not PARAMS[n].sensing and not n.startswith("dac.")
    }
    apply_to_spec(spec, model_side, cal)  # (the D/A's gains go to the calibration)
    spec.modelname = f"{spec.modelname}-identified"
    return spec.to_xml()


def _toml_value(v: Any) -> str:
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def fitted_calibration(cal: Calibration, values: dict[str, float]) -> str:
    doc = cal.model_dump()
    if "gauge.gain" in values:
        doc["strain"]["volts_per_metre"] = values["gauge.gain"]
    if "gauge.zero" in values:
        doc["strain"]["zero_volts"] = values["gauge.zero"]
    gains = list(doc["dac"]["gain"])
    for i, j in enumerate(("u1", "u2", "l1", "l2")):
        gains[i] = values.get(f"dac.gain.{j}", gains[i])
    doc["dac"]["gain"] = tuple(gains)
    Calibration.model_validate(doc)  # what is written loads
    lines = [
        "# Identified by `trep identify` (SPEC §14): the fitted values in, the rest as "
        "the host's calibration had them."
    ]
    for section, body in doc.items():
        lines.append(f"\n[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def _summary(fit: Fitted) -> str:
    rows = []
    for n, p in fit.params.items():
        lo = "—" if p["lo"] is None else f"{p['lo']:.5g}"
        hi = "—" if p["hi"] is None else f"{p['hi']:.5g}"
        ok = "yes" if p["identifiable"] else f"no: kept nominal; needs {html.escape(p['needs'])}"
        rows.append(
            f"<tr><td>{n}</td><td>{p['value']:.5g}</td><td>{lo} … {hi}</td>"
            f"<td>{p['nominal']:.5g}</td><td>{p['unit']}</td><td>{ok}</td></tr>"
        )
    res = "".join(
        f"<tr><td>{s}</td><td>{fit.residual_before[s]:.3g}</td>"
        f"<td>{fit.residual_after[s]:.3g}</td></tr>"
        for s in fit.residual_before
    )
    return (
        "<section style='padding:1em;font-family:sans-serif'><h2>TREP identification</h2>"
        f"<p>What fixed the scale of K_b, H_b and the gauge gain: {html.escape(fit.scale)}.</p>"
        "<table border=1 cellpadding=4><tr><th>parameter</th><th>value</th><th>95 %</th>"
        f"<th>nominal</th><th>unit</th><th>identifiable</th></tr>{''.join(rows)}</table>"
        "<h3>Residual, RMS (m, rad)</h3><table border=1 cellpadding=4><tr><th>signal</th>"
        f"<th>before</th><th>after</th></tr>{res}</table></section>"
    )


def report_html(fit: Fitted, work: Path) -> str:
    """The toolbox's default report (without its videos), its plotting library inlined
    and its web font dropped (no network here), our summary on top."""
    from mujoco import sysid

    parts = fit.parts
    problem = parts["problem"]
    work.mkdir(parents=True, exist_ok=True)
    sysid.default_report(
        problem.seqs,
        parts["initial"],
        parts["opt"],
        problem.residual_fn(),
        parts["result"],
        title="TREP identification",
        save_path=work,
        build_model=problem.build,
        generate_videos=False,
    )
    page = (work / "report.html").read_text(encoding="utf-8")
    import plotly

    js = (Path(plotly.__file__).parent / "package_data" / "plotly.min.js").read_text()
    page = re.sub(
        r'<script[^>]*src="https://cdn\.plot\.ly/[^"]*"[^>]*></script>',
        lambda _m: f"<script>{js}</script>",
        page,
    )
    page = re.sub(r"@import url\('https://fonts\.googleapis\.com[^)]*\);", "", page)
    return page.replace("<body>", "<body>" + _summary(fit), 1)


def write_all(out: Path, fit: Fitted, model_path: Path, cal: Calibration) -> None:
    parent = out.resolve().parent
    if not parent.is_dir():
        raise IdentifyError(f"--out {out}: its folder {parent} does not exist")
    if out.exists() and not out.is_dir():
        raise IdentifyError(f"--out {out} is a file, not a folder")
    try:
        work = Path(tempfile.mkdtemp(prefix=".identify-", dir=parent))
    except OSError as exc:
        raise IdentifyError(f"--out {out}: cannot write in {parent}: {exc.strerror}") from None
    try:
        texts = {
            "model.xml": fitted_model(model_path, cal, fit.values),
            "calibration.toml": fitted_calibration(cal, fit.values),
            "result.json": json.dumps(fit.as_json(), indent=1),
        }
        report = report_html(fit, work / "toolbox")
        texts["report.html"] = report
        for name, text in texts.items():
            (work / name).write_text(text, encoding="utf-8")
        mujoco.MjModel.from_xml_path(str(work / "model.xml"))  # what is written compiles
        out.mkdir(exist_ok=True)
        for name in FILES:
            os.replace(work / name, out / name)
    except OSError as exc:
        raise IdentifyError(f"--out {out}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
