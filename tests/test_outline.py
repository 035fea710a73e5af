"""Outline targets and the procrustes distance on constructed cases with known answers."""

import math
import warnings

import numpy as np
import pytest
import torch
from conftest import central_difference
from PIL import Image

from escherkit import metrics
from escherkit.fit.outline import (
    as_outline,
    load_outline,
    procrustes_align,
    procrustes_distance,
    procrustes_loss,
    resample_closed,
    signed_area,
    simplify_outline,
)

# an asymmetric heptagon (no mirror symmetry), counter-clockwise
SHAPE = np.array([[0.0, 0.0], [2.0, -0.3], [2.6, 0.8], [1.7, 1.1], [1.9, 2.2], [0.6, 1.6],
                  [-0.4, 1.9]])
SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def _disk(n=4000):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([np.cos(t), np.sin(t)], axis=1)


def _similar(P, angle=0.7, scale=3.5, shift=(4.0, -2.0)):
    c, s = math.cos(angle), math.sin(angle)
    return scale * P @ np.array([[c, -s], [s, c]]).T + np.asarray(shift)


def test_same_shape_moved_and_resampled_is_zero():
    # a rotated, scaled, shifted copy that starts elsewhere and is sampled densely
    copy = _similar(np.roll(resample_closed(SHAPE, 700), 123, axis=0))
    assert procrustes_distance(SHAPE, copy) < 1e-4
    assert procrustes_distance(copy, SHAPE) < 1e-4
    assert metrics.procrustes_distance(SHAPE, _similar(SHAPE)) < 1e-12
    # clockwise input is the same outline
    assert procrustes_distance(SHAPE[::-1], _similar(SHAPE)) < 1e-12


def test_square_against_disk_known_value():
    # continuous limit, computed by hand: with u(t) the square (side 2, perimeter 8) and
    # w(t) the unit circle, both by arc length, int |u|^2 = 4/3, int |w|^2 = 1 and
    # |int conj(u) w| = 8 sqrt(2) / pi^2 for every shift, so d = 1 - 96 / pi^4
    known = 1.0 - 96.0 / math.pi ** 4
    assert procrustes_distance(SQUARE, _disk(), n=2000) == pytest.approx(known, abs=2e-6)
    assert procrustes_distance(_disk(), SQUARE, n=2000) == pytest.approx(known, abs=2e-6)


def test_no_reflection_and_a_different_shape_is_far():
    mirror = SHAPE * np.array([-1.0, 1.0])
    assert procrustes_distance(SHAPE, mirror) > 0.02
    assert procrustes_distance(SHAPE, SQUARE) > 0.02


def test_align_recovers_the_similarity():
    a = procrustes_align(SHAPE, _similar(SHAPE, angle=0.7, scale=3.5, shift=(4, -2)))
    assert a["distance"] < 1e-12
    assert a["rotation"] == pytest.approx(0.7) and a["scale"] == pytest.approx(3.5)
    np.testing.assert_allclose(a["translation"], [4.0, -2.0], atol=1e-9)


def test_loss_matches_distance_and_gradient_is_right():
    target = torch.from_numpy(resample_closed(_similar(SQUARE), 60))
    target = target - target.mean(0)
    P = torch.tensor(SHAPE, dtype=torch.float64)
    loss, shift = procrustes_loss(P, target, 60)
    assert float(loss) == pytest.approx(procrustes_distance(SHAPE, SQUARE, n=60), abs=1e-12)

    def f(p):
        return procrustes_loss(p, target, 60, shift=shift)[0]

    # away from the resampling kinks the loss is smooth: finite differences agree
    assert torch.autograd.gradcheck(f, (P.clone().requires_grad_(True),), eps=1e-7,
                                    atol=1e-5)


def test_as_outline_errors_name_what_was_expected():
    with pytest.raises(ValueError, match=r"shape \(b, 2\)"):
        as_outline(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="at least 3"):
        as_outline([[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="positive area"):
        as_outline([[0, 0], [1, 1], [2, 2]])
    with pytest.raises(ValueError, match="finite"):
        as_outline([[0, 0], [1, np.nan], [2, 2]])
    assert signed_area(as_outline(SHAPE[::-1])) > 0  # turned counter-clockwise


def _png(path, mask, mode="L"):
    img = np.where(mask, 60, 255).astype(np.uint8)
    Image.fromarray(img, mode=mode).save(path)
    return path


def test_png_outer_contour_ignores_holes(tmp_path):
    m = np.zeros((80, 80), dtype=bool)
    m[10:70, 10:70] = True
    m[30:50, 30:50] = False  # a hole
    P = load_outline(_png(tmp_path / "ring.png", m))
    assert abs(signed_area(P)) == pytest.approx(60 * 60, rel=0.03)
    assert procrustes_distance(P, SQUARE) < 1e-3


def test_png_several_components_warns_and_keeps_the_largest(tmp_path):
    m = np.zeros((80, 80), dtype=bool)
    m[5:45, 5:45] = True
    m[60:70, 60:75] = True
    with pytest.warns(UserWarning, match="2 separate components"):
        P = load_outline(_png(tmp_path / "two.png", m))
    assert abs(signed_area(P)) == pytest.approx(40 * 40, rel=0.03)


def test_bad_files_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="blank.png': expected a figure, got a picture of one "
                                         "colour"):
        load_outline(_png(tmp_path / "blank.png", np.zeros((20, 20), dtype=bool)))
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png at all")
    with pytest.raises(ValueError, match="broken.png': expected a PNG, JPEG or WebP picture"):
        load_outline(bad)
    bow = tmp_path / "bow.txt"
    bow.write_text("0 0\n4 0\n4 4\n2 -2\n0 4\n")
    with pytest.raises(ValueError, match="self-intersecting"):
        load_outline(bow)
    junk = tmp_path / "junk.txt"
    junk.write_text("a b\nc d\n")
    with pytest.raises(ValueError, match="polygon text file"):
        load_outline(junk)
    with pytest.raises(ValueError, match="no such file"):
        load_outline(tmp_path / "nowhere.png")
    other = tmp_path / "shape.bmp"
    other.write_bytes(b"x")
    with pytest.raises(ValueError, match=r"picture \(\.png, \.jpg, \.webp\), an \.svg"):
        load_outline(other)


def test_svg_first_closed_path_without_its_holes(tmp_path):
    svg = tmp_path / "s.svg"
    svg.write_text(
        '<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 100 100">'
        '<path d="M 10 10 L 40 10" stroke="black"/>'  # open: skipped
        '<path d="M 10 10 L 90 10 L 90 60 L 10 60 Z M 30 30 L 40 30 L 40 40 Z"/>'
        '<path d="M 0 0 L 5 0 L 5 5 Z"/></svg>')
    P = load_outline(svg)
    assert abs(signed_area(P)) == pytest.approx(80 * 50, rel=1e-6)
    rect = np.array([[0, 0], [8, 0], [8, 5], [0, 5]], dtype=float)
    assert procrustes_distance(P, rect) < 1e-3
    none = tmp_path / "open.svg"
    none.write_text('<svg xmlns="http://www.w3.org/2000/svg"><path d="M 0 0 L 5 5"/></svg>')
    with pytest.raises(ValueError, match="closed path"):
        load_outline(none)


def test_text_polygon_and_simplify(tmp_path):
    f = tmp_path / "p.txt"
    f.write_text("# a comment\n" + "\n".join(f"{x} {y}" for x, y in SHAPE) + "\n")
    np.testing.assert_allclose(load_outline(f), SHAPE)
    dense = resample_closed(_disk(), 500)
    S = simplify_outline(dense, 40)
    assert len(S) <= 40 and procrustes_distance(S, dense) < 2e-3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        P = load_outline("bird")  # a shipped target: one component, no warning
    assert len(P) > 100 and signed_area(P) > 0


def _legs(n=50, seed=3):
    """A star with thin legs, its vertices unevenly spaced (so that starting at another
    vertex shifts the arc-length samples by a fraction of a sample)."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = 1.0 + 0.7 * np.cos(6 * t) ** 8
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1)


def test_distance_does_not_depend_on_where_either_outline_starts():
    from escherkit.fit.outline import _shift_scores

    P, Q = _legs(), _similar(_legs(57, seed=8), angle=0.3)
    d0 = procrustes_distance(P, Q)
    tile_rolled = [procrustes_distance(np.roll(P, k, axis=0), Q) for k in range(len(P))]
    target_rolled = [procrustes_distance(P, np.roll(Q, k, axis=0)) for k in range(len(Q))]
    assert max(abs(d - d0) for d in tile_rolled + target_rolled) < 1e-9
    assert max(procrustes_distance(np.roll(P, k, axis=0), P) for k in range(len(P))) < 1e-9

    # whole-sample shifts of samples from each outline's first vertex (the old distance)
    def whole(u, w, n=120):
        u, w = resample_closed(u, n), resample_closed(w, n)
        return float(_shift_scores(u - u.mean(0), w - w.mean(0)).min())

    old = [whole(np.roll(P, k, axis=0), Q) for k in range(len(P))]
    assert max(old) - min(old) > 1e-4
    # and the continuous phase is never farther than the best whole-sample shift
    assert d0 <= min(whole(P, np.roll(Q, k, axis=0)) for k in range(len(Q))) + 1e-12 or \
        d0 <= whole(P, Q) + 1e-12


def test_batched_resampling_and_numpy_gradient_agree_with_the_torch_loss():
    from escherkit.fit.outline import procrustes_value_grad, resample_batch, target_samples

    P = _legs()
    Ps = np.stack([P, 2.0 * P[::-1], np.roll(P, 7, axis=0)])
    for phase in (0.0, 0.37, 118.9):
        batch = resample_batch(Ps, 120, phase)
        for k in range(3):
            np.testing.assert_allclose(batch[k], resample_closed(Ps[k], 120, phase),
                                       atol=1e-12)
    w = target_samples(_similar(SHAPE), 120)
    for phase in (0.0, 3.37, 118.9):
        d, g = procrustes_value_grad(P, w, 120, phase)
        Pt = torch.tensor(P, requires_grad=True)
        loss, _ = procrustes_loss(Pt, torch.from_numpy(w), 120, shift=phase)
        loss.backward()
        assert d == pytest.approx(float(loss.detach()), abs=1e-14)
        np.testing.assert_allclose(g, Pt.grad.numpy(), atol=1e-12)


def test_a_text_target_is_refused_without_quoting_its_contents(tmp_path):
    """A link or a file of other text: the message names the file, never its text; a
    polygon of 1e300 coordinates is one line, not an OverflowError."""
    from escherkit.fit.outline import load_outline

    secret = tmp_path / "passwd.txt"
    secret.write_text("root:x:0:0:do-not-print-me\n")
    with pytest.raises(ValueError) as err:
        load_outline(secret)
    assert str(secret) in str(err.value) and "do-not-print-me" not in str(err.value)
    huge = tmp_path / "huge.txt"
    huge.write_text("0 0\n1e300 0\n1e300 1e300\n0 1e300\n")
    with pytest.raises(ValueError, match="float64 can square"):
        load_outline(huge)


def _thread_outline():
    """A unit square with a thread of width 0.01 standing on its top side (ccw)."""
    return np.array([[0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1], [0.505, 1], [0.505, 1.3],
                     [0.5, 1.6], [0.495, 1.3], [0.495, 1], [0, 1], [0, 0.5]], float)


def test_thinness_is_zero_on_a_wide_outline_and_its_gradient_matches_differences():
    from escherkit.fit.outline import thinness_value_grad
    square = np.array([[0, 0], [0.5, 0], [1, 0], [1, 1], [0.5, 1], [0, 1]], float)
    value, grad = thinness_value_grad(square, 0.1, math.radians(10))
    assert value == 0.0 and not grad.any()
    P = _thread_outline()
    for angle in (0.0, math.radians(10)):
        value, grad = thinness_value_grad(P, 0.1, angle)
        assert value > 0
        num = central_difference(lambda Q, a=angle: thinness_value_grad(Q, 0.1, a)[0], P,
                                 1e-7)
        np.testing.assert_allclose(grad, num, atol=1e-6 * np.abs(grad).max())
    # the thread's two sides pushed apart lowers it; wider than ``width``: nothing left
    wide = P.copy()
    wide[5:7, 0] += 0.2
    wide[8:10, 0] -= 0.2
    assert thinness_value_grad(wide, 0.1)[0] == 0.0


def test_thinness_counts_a_needle_tip_but_not_a_slit():
    from escherkit.fit.outline import thinness_value_grad
    needle = np.array([[0, 0], [1, 0], [1, 1], [0.6, 1], [0.5, 3.0], [0.4, 1], [0, 1]], float)
    slit = np.array([[0, 0], [1, 0], [1, 1], [0.6, 1], [0.5, 0.2], [0.4, 1], [0, 1]], float)
    angle = math.radians(10)   # the needle's tip is 5.7 degrees, the slit's 360 - 28
    assert thinness_value_grad(needle, 1e-9, angle)[0] > 0
    assert thinness_value_grad(slit, 1e-9, angle)[0] == 0.0


def test_fit_config_refuses_a_negative_width_or_angle():
    from escherkit.fit.escherize import FitConfig
    with pytest.raises(ValueError, match="min_width"):
        FitConfig(min_width=-0.1)
    with pytest.raises(ValueError, match="min_angle"):
        FitConfig(min_angle=120)
