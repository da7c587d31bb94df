"""Measure `trace_image` on photos as people take them: python benchmarks/photo_study.py [--out docs/results/photos.md]

The questions (issue 32 §2, §5): Is a flat-cut rod traced to its end faces? Is the clamp angle right where a rod
that curves at its clamp leaves a fixture? Is the rod found among a ruler, a stand and clutter? Does a printed
marker give the scale and undo a 20 degree camera tilt? The answers' page: docs/results/photos.md (this
script writes it) and docs/calibration.md §6.

Every photo is rendered here (`rodnet.targets.render`) from a known curve: rods hanging under gravity come from
scipy's `solve_bvp` on the paper's full ODE (`rodnet.reference`), which shares nothing with the tracer; the truth
is the drawn centreline, and theta0 the one the rod was solved with. The design's theta0 is the one the image
target's smooth fit estimates (`make_target("image", ...).theta0`), as train.py uses it. Needs the photo extra
(OpenCV) for the marker rows.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from rodnet.reference import bvp_reference
from rodnet.targets import make_target
from rodnet.targets.geometry import chord_length, distance_to_polyline
from rodnet.targets.image import trace_image
from rodnet.targets.render import disc_shape, render_stroke, render_tilted, ruler_shapes, stand_shapes

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table  # noqa: E402

LINE = np.stack((np.linspace(0.0, 1.0, 400), -0.25 * np.linspace(0.0, 1.0, 400) ** 2), axis=1)


def rod(kappa0, eta: float, theta0: float) -> np.ndarray:
    q = bvp_reference(kappa0, eta, theta0=theta0, n_eta=12, tol=1e-8)(np.linspace(0.0, 1.0, 2001))
    return np.stack((q[4], q[5]), axis=1)


def flat_ends() -> str:
    rows = []
    for caps in ("flat", "round"):
        for width in (6.0, 8.0, 12.0, 16.0):
            img, truth = render_stroke(LINE, shape=(600, 700), width_px=width, margin_px=75, caps=caps, seed=1,
                                       jpeg_quality=70)
            length = chord_length(truth)[-1]
            for ends in ("auto", caps):
                pts, info = trace_image(img, n_points=401, ends=ends, return_info=True)
                err = max(np.linalg.norm(pts[0] - truth[0]), np.linalg.norm(pts[-1] - truth[-1]))
                rows.append((caps, f"{width:g}", ends, "/".join(info["end_caps"]), f"{length:.1f}",
                             f"{info['traced_length_px']:.1f}", f"{info['traced_length_px'] / length - 1:+.2%}",
                             f"{err:.2f}"))
    return markdown_table(("drawn caps", "width px", "ends=", "caps found", "drawn px", "traced px", "length error",
                           "worst end px"), rows)


def clamp_angle(tmp: Path) -> str:
    pts = rod(lambda s: 3.0 * np.sin(4.0 * s) - 1.0, 10.0, -0.4)
    rows = []
    for width in (6.0, 9.0, 12.0, 16.0):
        for seed in (0, 1):
            img, truth = render_stroke(pts, shape=(720, 960), width_px=width, margin_px=90, fixture=(70.0, 110.0),
                                       specks=4, seed=seed, jpeg_quality=75)
            path = tmp / f"clamp_{width:g}_{seed}.jpg"
            Image.fromarray(img).save(path, quality=95)
            target = make_target("image", path=str(path))
            trace = target.meta["trace"]
            clamp = np.linalg.norm(np.array(trace["clamp_px"]) - (-truth[0, 1], truth[0, 0]))
            rows.append((f"{width:g}", seed, trace["clamp_source"], f"{target.theta0:+.4f}",
                         f"{np.degrees(target.theta0 + 0.4):+.2f}", f"{clamp:.2f}"))
    return markdown_table(("width px", "seed", "clamp source", "design theta0 (true -0.4)", "error deg",
                           "clamp error px"), rows)


def among_things() -> str:
    pts = rod(lambda s: 1.5 + 2.0 * s, 10.0, 0.3)
    shapes = (ruler_shapes((850.0, -900.0), np.pi / 2, 600.0) + stand_shapes((100.0, -960.0), 600.0)
              + [disc_shape((880.0, -150.0), 22.0), disc_shape((500.0, -850.0), 15.0)])
    img, truth = render_stroke(pts, shape=(1000, 1000), width_px=9.0, margin_px=200, specks=4, seed=4,
                               jpeg_quality=80, fixture=(70.0, 110.0), shapes=shapes)
    length = chord_length(truth)[-1]
    p, info = trace_image(img, n_points=201, return_info=True)
    rms = float(np.sqrt(np.mean(distance_to_polyline(p, truth) ** 2)))
    named = "; ".join(f"{o['kind']} {o['area_px']} px" for o in info["objects_ignored"])
    return markdown_table(("clamp source", "clamp error px", "RMS / length", "length error", "objects named"),
                          [(info["clamp_source"], f"{np.linalg.norm(p[0] - truth[0]):.2f}", f"{rms / length:.1e}",
                            f"{info['traced_length_px'] / length - 1:+.2%}", named)])


def marker_tilt() -> str:
    pts = rod(lambda s: 1.5 + 2.0 * s, 10.0, 0.3)
    rows = []
    for kind, side_px, size_mm in (("checkerboard", 36, 25.0), ("aruco", 200, 60.0), ("aruco", 120, 60.0)):
        marker = {"kind": kind, "size_mm": size_mm, "pattern": [7, 5]}
        for seed in (1, 2, 3, 4):
            img, truth, _ = render_tilted(pts, tilt_deg=20.0, marker=kind, square_px=side_px, fixture=(70.0, 110.0),
                                          seed=seed)
            length_mm = chord_length(truth)[-1] * size_mm / side_px
            t0 = time.perf_counter()
            _, info = trace_image(img, px_to_m="auto", marker=marker, return_info=True)
            wall = time.perf_counter() - t0
            _, naive = trace_image(img, px_to_m=info["marker"]["mm_per_px"] / 1e3, return_info=True)
            rows.append((kind, side_px, seed, f"{length_mm:.1f}", f"{info['traced_length'] * 1e3:.1f}",
                         f"{info['traced_length'] * 1e3 / length_mm - 1:+.2%}",
                         f"{naive['traced_length'] * 1e3 / length_mm - 1:+.2%}", f"{wall:.1f}"))
    return markdown_table(("marker", "side px", "seed", "true mm", "traced mm", "error", "marker scale only",
                           "trace s"), rows)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/results/photos.md")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        parts = [("Flat-cut ends (§5): a 550 px rod, round or flat caps, 6-16 px wide, camera effects and JPEG 70",
                  flat_ends()),
                 ("The clamp angle at a fixture (§2): eta = 10, kappa0 = 3 sin 4s - 1, theta0 = -0.4, a 70 x 110 px "
                  "block, uneven light, noise, JPEG", clamp_angle(Path(tmp))),
                 ("A ruler, a stand and clutter in view (§2): the curved rod with its fixture on a 1000 px page",
                  among_things()),
                 ("A marker at 20 degrees of camera tilt (§2): px_to_m=auto; 'marker scale only' traces the tilted "
                  "photo with the marker's mm per px and no homography", marker_tilt())]
    text = ["# Photos as people take them (`benchmarks/photo_study.py`)", "",
            "Rendered photos of known curves, traced by `rodnet.targets.trace_image`; see docs/calibration.md §6.",
            ""]
    for title, table in parts:
        text += [f"## {title}", "", table, ""]
    Path(args.out).write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
