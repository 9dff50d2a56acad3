"""Rotated 3D IoU from the outside: Shapely (GEOS) polygon intersection for every golden
IoU in iou3d_elementwise, iou3d_pairwise and iou_loss (spec/iou3d.md).

Boxes are [x, y, z, dx, dy, dz, heading] (LiDAR frame, centred). Each pair is translated
so that box a's centre is the origin before the polygons are built (the IoU is
translation invariant; this keeps 10 km boxes well conditioned for both sides).
"""

import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from liga_ref_fixtures import load_suite


def corners(box, origin):
    x, y, _, dx, dy, _, h = box
    c, s = math.cos(h), math.sin(h)
    cx, cy = x - origin[0], y - origin[1]
    local = [(-dx / 2, -dy / 2), (dx / 2, -dy / 2), (dx / 2, dy / 2), (-dx / 2, dy / 2)]
    return [(cx + (u * c - v * s), cy + (u * s + v * c)) for u, v in local]


def shapely_iou(a, b, union_floor):
    origin = (a[0], a[1])
    pa, pb = Polygon(corners(a, origin)), Polygon(corners(b, origin))
    area = pa.intersection(pb).area
    top = min(a[2] + a[5] / 2, b[2] + b[5] / 2)
    bottom = max(a[2] - a[5] / 2, b[2] - b[5] / 2)
    h = max(top - bottom, 0.0)
    inter = area * h
    union = a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter
    return inter / max(union, union_floor), area, min(a[3] * a[4], b[3] * b[4])


def pairs_of(fixture):
    """(label, a, b, union_floor, iou, bev_overlap or None) for every golden pair."""
    out = []
    for group, case in fixture.cases():
        if fixture.op == "iou_loss":
            floor = group.params["iou"]["union_floor"]
            a_rows, b_rows = case.outputs["pred_boxes"], case.inputs["gt_boxes"]
            for i in range(a_rows.shape[0]):
                out.append((f"{case.name}[{i}]", a_rows[i], b_rows[i], floor, case.outputs["iou"][i], None))
        elif fixture.op == "iou3d_elementwise":
            floor = group.params["union_floor"]
            a_rows, b_rows = case.inputs["boxes_a"], case.inputs["boxes_b"]
            for i in range(a_rows.shape[0]):
                out.append((f"{case.name}[{i}]", a_rows[i], b_rows[i], floor, case.outputs["iou"][i], case.outputs["bev_overlap"][i]))
        elif fixture.op == "iou3d_pairwise":
            floor = group.params["union_floor"]
            a_rows, b_rows = case.inputs["boxes_a"], case.inputs["boxes_b"]
            for i in range(a_rows.shape[0]):
                for j in range(b_rows.shape[0]):
                    out.append((f"{case.name}[{i},{j}]", a_rows[i], b_rows[j], floor, case.outputs["iou"][i, j], None))
    return out


def all_pairs(fixtures_dir):
    ops = ("iou3d_elementwise", "iou3d_pairwise", "iou_loss")
    suite = [f for f in load_suite(fixtures_dir) if f.op in ops]
    assert sorted(f.op for f in suite) == sorted(ops)
    pairs = [p for f in suite for p in pairs_of(f)]
    assert len(pairs) > 60
    return pairs


def test_every_golden_iou_matches_shapely(fixtures_dir):
    for label, a, b, floor, iou, bev in all_pairs(fixtures_dir):
        want, area, small = shapely_iou(a, b, floor)
        assert 0.0 <= iou <= 1.0, label
        # BEV overlap: 1e-12 relative to the overlap, or to 1e-3 of the smaller
        # rectangle for slivers (both shoelace sums cancel there).
        if bev is not None:
            assert abs(bev - area) <= 1e-12 * max(area, 1e-3 * small), (label, bev, area)
        assert abs(iou - want) <= 1e-12 + 1e-10 * abs(want), (label, iou, want)


def test_identical_rows_give_exactly_one_above_the_floor(fixtures_dir):
    seen = 0
    for label, a, b, floor, iou, _ in all_pairs(fixtures_dir):
        if np.array_equal(a, b) and a[3] * a[4] * a[5] >= floor:
            assert iou == 1.0, label
            seen += 1
    assert seen >= 5


def test_upstream_margin_cases_have_a_corner_within_one_centimetre(fixtures_dir):
    """Every case flagged `upstream_margin` has some corner outside the other box by
    more than 1e-6 m and less than 1 cm (the band the upstream kernel wrongly counts)."""
    suite = {f.op: f for f in load_suite(fixtures_dir)}
    flagged = 0
    for op in ("iou3d_elementwise", "iou3d_pairwise", "iou_loss"):
        per_case = {}
        for label, a, b, *_ in pairs_of(suite[op]):
            per_case.setdefault(label.split("[")[0], []).append((a, b))
        for group, case in suite[op].cases():
            def in_band(outer, inner):
                pts = np.array(corners(inner, (outer[0], outer[1])))
                c, s = math.cos(outer[6]), math.sin(outer[6])
                u = np.abs(pts[:, 0] * c + pts[:, 1] * s)
                v = np.abs(-pts[:, 0] * s + pts[:, 1] * c)
                out_by = np.maximum(u - outer[3] / 2, v - outer[4] / 2)
                inside_margin = (u < outer[3] / 2 + 1e-2) & (v < outer[4] / 2 + 1e-2)
                return bool(np.any(inside_margin & (out_by > 1e-6)))
            hit = any(in_band(a, b) or in_band(b, a) for a, b in per_case[case.name])
            assert hit == ("upstream_margin" in case.flags), (op, case.name)
            flagged += hit
    assert flagged >= 3
