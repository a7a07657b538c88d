"""The Foxglove layout shipped in docs/foxglove/trep-layout.json (SPEC §6.1), built with
foxglove-sdk's layout types: the robot in 3D from above (world frame), and the
usual plots: base deflection (true, gauge, observer), det J per arm, joint speeds,
and the sign and latch.  `python -m server.tools.foxglove_layout` writes it again."""

from __future__ import annotations

import logging
from pathlib import Path

import foxglove.layouts as fl

log = logging.getLogger(__name__)
OUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "trep-layout.json"


def _plot(title: str, *paths: tuple[str, str]) -> fl.SplitItem:
    series = [fl.PlotSeries(value=f"/state.{v}", label=label) for v, label in paths]
    return fl.SplitItem(
        content=fl.PlotPanel(title=title, config=fl.PlotConfig(paths=series, show_legend=True))
    )


def layout() -> fl.Layout:
    view = fl.ThreeDeeConfig(fixed_frame="world", follow_tf="world")
    three_d = fl.ThreeDeePanel(title="TREP (from above)", config=view)
    plots = fl.SplitContainer(
        direction="column",
        items=[
            _plot(
                "base deflection [m]",
                ("x_b", "x_b (true)"),
                ("defl_meas", "gauge"),
                ("xb_est", "observer"),
            ),
            _plot("det J", ("det_j_u", "upper"), ("det_j_l", "lower")),
            _plot(
                "joint speeds [rad/s]",
                ("dq_u1", "u1"),
                ("dq_u2", "u2"),
                ("dq_l1", "l1"),
                ("dq_l2", "l2"),
            ),
            _plot(
                "sign / latch (upper)",
                ("sigma_u", "σ"),
                ("latch_u", "latch"),
                ("mismatch_u", "mismatch"),
            ),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(content=three_d, proportion=1.2),
                fl.SplitItem(content=plots, proportion=1.0),
            ],
        )
    )


def main() -> int:
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(layout().to_json() + "\n")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    log.info("wrote %s", OUT)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
