"""A sweep's `report.html`: heat maps of each figure over the first two grid keys (per
preset, the mean over inputs and any further keys), and the best cells per figure.
Static HTML and PNGs beside it: no script, no CDN."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import numpy as np

# The figures mapped and ranked, lowest best; how each is shown.
RANKED = (
    ("base_peak_m", "base peak [mm]", 1e3),
    ("base_rms_m", "base RMS [mm]", 1e3),
    ("settle_s", "settle after last release [s]", 1.0),
    ("tip_dir_err_p99_deg", "tip direction error p99 [°]", 1.0),
)
BEST = 5  # cells listed per figure


def write_report(out: Path, rows: list[dict[str, Any]], grid, presets, inputs) -> None:
    maps = _heat_maps(out, rows, grid, presets) if len(grid.keys) >= 2 else []
    keys = list(grid.keys)
    parts = [
        "<!doctype html><meta charset=utf-8><title>Parameter sweep</title>",
        "<style>body{font:14px system-ui,sans-serif;margin:2em;color:#111}"
        "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #999;"
        "padding:3px 7px;text-align:right}td.l{text-align:left;font-family:monospace}"
        "img{max-width:48%;margin:0.5%}</style>",
        "<h1>Parameter sweep</h1>",
        f"<p>{len(rows)} cells: {len(inputs)} input(s) × {len(presets)} preset(s) × "
        f"{_points(grid)} grid point(s), each one replay on the sim plant (the model's "
        "servo bandwidth, sensor noise and limits). Inputs: "
        + ", ".join(f"<code>{html.escape(Path(i).name)}</code>" for i in inputs)
        + ". Grid: "
        + (
            ", ".join(
                f"<code>{html.escape(k)}</code> ∈ {{{html.escape(', '.join(v))}}}"
                for k, v in zip(grid.keys, grid.values, strict=True)
            )
            or "none"
        )
        + '. All cells: <a href="results.parquet">results.parquet</a>.</p>',
    ]
    stalled = [r for r in rows if not r["followed"]]
    if stalled:
        parts.append(
            f"<p><b>{len(stalled)} cell(s) did not follow the stick</b> (their tips "
            "travelled under 10 % of the input's longest tip path): left out of the "
            "rankings below.</p>"
        )
    if len(grid.keys) < 2:
        parts.append(
            f"<p>No heat map: the grid has {len(grid.keys)} key(s); give two "
            "--grid keys to map a figure over them.</p>"
        )
    for title, png in maps:
        parts.append(f'<img src="{png}" alt="{html.escape(title)}">')
    for name, label, scale in RANKED:
        ranked = sorted(
            (r for r in rows if r["followed"] and r[name] is not None), key=lambda r: r[name]
        )[:BEST]
        parts.append(f"<h2>Best cells: {html.escape(label)}</h2>")
        if not ranked:
            parts.append("<p>— (no cell has this figure)</p>")
            continue
        head = ["input", "preset", *keys, label]
        parts.append("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>")
        for r in ranked:
            cells = [Path(r["input"]).name, r["preset"], *(r[k] for k in keys)]
            parts.append(
                "<tr>"
                + "".join(f'<td class="l">{html.escape(str(c))}</td>' for c in cells)
                + f"<td>{r[name] * scale:.4g}</td></tr>"
            )
        parts.append("</table>")
    (out / "report.html").write_text("".join(parts) + "\n")


def _points(grid) -> int:
    return int(np.prod([len(v) for v in grid.values])) if grid.values else 1


def _heat_maps(out: Path, rows, grid, presets) -> list[tuple[str, str]]:
    """One PNG per (figure, preset) over the first two grid keys; (title, file)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kx, ky = grid.keys[0], grid.keys[1]
    vx, vy = grid.values[0], grid.values[1]
    made = []
    for name, label, scale in RANKED[:3]:
        for p in presets:
            z = np.full((len(vy), len(vx)), np.nan)
            for iy, y in enumerate(vy):
                for ix, x in enumerate(vx):
                    vals = [
                        r[name]
                        for r in rows
                        if r["preset"] == p
                        and _is(r[kx], x)
                        and _is(r[ky], y)
                        and r[name] is not None
                    ]
                    if vals:
                        z[iy, ix] = float(np.mean(vals)) * scale
            fig, ax = plt.subplots(figsize=(5.2, 4), dpi=100)
            im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(vx)), vx)
            ax.set_yticks(range(len(vy)), vy)
            ax.set(xlabel=kx, ylabel=ky, title=f"{p}: {label}")
            for iy in range(len(vy)):
                for ix in range(len(vx)):
                    text = "—" if np.isnan(z[iy, ix]) else f"{z[iy, ix]:.3g}"
                    ax.text(
                        ix,
                        iy,
                        text,
                        ha="center",
                        va="center",
                        fontsize=8,
                        color="k" if np.isnan(z[iy, ix]) else "w",
                    )
            fig.colorbar(im, ax=ax)
            fig.tight_layout()
            png = f"map-{name}-{p}.png"
            fig.savefig(out / png)
            plt.close(fig)
            made.append((f"{p}: {label} over {kx} and {ky}", png))
    return made


def _is(a: Any, text: str) -> bool:
    """A row's grid value (a float when the key's values are numbers) is this one."""
    return a == text or (isinstance(a, float) and a == float(text))
