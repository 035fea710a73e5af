"""Tests of escherkit.render: coverage = area, gradients, texture fidelity, id map, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from escherkit.render import (
    Camera,
    barycentrics,
    boundary_edges,
    coverage,
    frame_tile,
    interpolate,
    nvdiffrast_available,
    random_similarity,
    rasterize,
    render_tiles,
    texture,
)


def grid_mesh(n: int):
    """Regular triangulation of the unit square: V (n*n, 2) float64, F (m, 3) CCW, loop.

    ``loop`` lists the boundary vertices counter-clockwise (for the shoelace formula).
    """
    t = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    y, x = torch.meshgrid(t, t, indexing="ij")
    V = torch.stack((x.reshape(-1), y.reshape(-1)), dim=1)
    idx = torch.arange(n * n).view(n, n)  # idx[row, col], row = y, col = x
    a, b = idx[:-1, :-1].reshape(-1), idx[:-1, 1:].reshape(-1)
    c, d = idx[1:, 1:].reshape(-1), idx[1:, :-1].reshape(-1)
    faces = torch.cat((torch.stack((a, b, c), 1), torch.stack((a, c, d), 1)))
    loop = torch.cat((idx[0, :-1], idx[:-1, -1], idx[-1, 1:].flip(0), idx[1:, 0].flip(0)))
    return V, faces, loop


def deform(V: torch.Tensor, amount: float = 0.08) -> torch.Tensor:
    """Smooth displacement with a wavy (non-convex) outline that keeps triangles positive."""
    w = 2.0 * math.pi
    return V + amount * torch.stack((torch.sin(w * V[:, 1]), torch.sin(w * V[:, 0])), dim=1)


def signed_areas(V, faces):
    e1, e2 = V[faces[:, 1]] - V[faces[:, 0]], V[faces[:, 2]] - V[faces[:, 0]]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def shoelace(P: torch.Tensor) -> torch.Tensor:
    """Area of the closed CCW polygon P (k, 2)."""
    Q = P.roll(-1, dims=0)
    return 0.5 * (P[:, 0] * Q[:, 1] - Q[:, 0] * P[:, 1]).sum()


def smooth_texture(channels: int, size: int, dtype=torch.float32) -> torch.Tensor:
    t = (torch.arange(size, dtype=torch.float64) + 0.5) / size
    y, x = torch.meshgrid(t, t, indexing="ij")
    planes = [
        0.5 + 0.25 * torch.sin(2 * math.pi * (x + 0.3 * c)) * torch.cos(3 * math.pi * y)
        + 0.1 * torch.cos(5 * math.pi * (x + y))
        for c in range(channels)
    ]
    return torch.stack(planes).to(dtype)


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(10.0 * torch.log10(1.0 / ((a - b) ** 2).mean()))


@pytest.fixture(scope="module")
def meshes():
    V, faces, loop = grid_mesh(21)
    Vd = deform(V)
    assert bool((signed_areas(Vd, faces) > 0).all())
    return {"square": V, "deformed": Vd, "faces": faces, "loop": loop, "uv": V.clone()}


@pytest.mark.parametrize("shape", ["square", "deformed"])
def test_alpha_sum_equals_polygon_area(meshes, shape):
    V, faces, loop = meshes[shape], meshes["faces"], meshes["loop"]
    cam = frame_tile(V, 256, 256, margin=0.1)
    out = render_tiles(V, faces, meshes["uv"], torch.ones(1, 1, 1), cam, 256, 256)
    pixel_area = cam.pixels_per_unit(256, 256)[0] ** -2
    area = float(out.alpha.sum() * pixel_area)
    assert area == pytest.approx(float(shoelace(V[loop])), rel=5e-3)
    assert float(out.alpha.min()) >= 0.0 and float(out.alpha.max()) <= 1.0
    perimeter_px = float((V[loop] - V[loop].roll(1, 0)).norm(dim=1).sum() / pixel_area**0.5)
    fringe = int(((out.alpha > 1e-9) & (out.alpha < 1 - 1e-9)).sum())
    assert perimeter_px < fringe < 3 * perimeter_px  # fractional alpha only along the outline


@pytest.mark.parametrize("shape", ["square", "deformed"])
def test_alpha_gradient_matches_shoelace_derivative(meshes, shape):
    V0, faces, loop = meshes[shape], meshes["faces"], meshes["loop"]
    cam = frame_tile(V0, 256, 256, margin=0.1, phi=0.3)
    V = V0.clone().requires_grad_(True)
    alpha, _ = coverage(cam.to_pixels(V, 256, 256), faces, 256, 256)
    (alpha.sum() * cam.pixels_per_unit(256, 256)[0] ** -2).backward()
    P = V0[loop].clone().requires_grad_(True)
    (analytic,) = torch.autograd.grad(shoelace(P), P)
    got = V.grad[loop]
    assert float((got - analytic).norm() / analytic.norm()) < 0.02
    interior = torch.ones(V.shape[0], dtype=torch.bool)
    interior[loop] = False
    assert float(V.grad[interior].abs().max()) < 1e-9 * float(analytic.norm())


def test_textured_loss_gradient_matches_finite_differences():
    V0, faces, loop = grid_mesh(6)
    uv = V0.clone()
    V0 = deform(V0, 0.05)
    tex = smooth_texture(1, 16, torch.float64)  # magnified: mip level 0 everywhere
    H = W = 40
    weights = torch.rand(1, 1, H, W, generator=torch.Generator().manual_seed(1), dtype=V0.dtype)
    base = frame_tile(V0, H, W, margin=0.15, phi=0.2)

    def loss(V, phi):
        cam = Camera(phi=phi, scale=base.scale, translation=base.translation)
        out = render_tiles(V, faces, uv, tex, cam, H, W, background=0.3)
        return (out.image * weights).sum()

    V = V0.clone().requires_grad_(True)
    phi = base.phi.clone().requires_grad_(True)
    gV, gphi = torch.autograd.grad(loss(V, phi), (V, phi))
    eps = 1e-6
    checks = [(int(loop[3]), 0), (int(loop[7]), 1), (int(loop[12]), 0), (14, 0), (15, 1)]
    for vertex, axis in checks:
        step = torch.zeros_like(V0)
        step[vertex, axis] = eps
        with torch.no_grad():
            fd = (loss(V0 + step, base.phi) - loss(V0 - step, base.phi)) / (2 * eps)
        assert float(gV[vertex, axis]) == pytest.approx(float(fd), rel=1e-3, abs=1e-4)
    with torch.no_grad():
        fd = (loss(V0, base.phi + eps) - loss(V0, base.phi - eps)) / (2 * eps)
    assert float(gphi[0]) == pytest.approx(float(fd), rel=1e-3, abs=1e-4)


@pytest.mark.parametrize("channels", [1, 3])
def test_undeformed_tile_reproduces_texture(meshes, channels):
    V, faces, uv = meshes["square"], meshes["faces"], meshes["uv"]
    noise = torch.rand(channels, 1024, 1024, generator=torch.Generator().manual_seed(0))
    tex = 0.8 * smooth_texture(channels, 1024) + 0.2 * noise  # noise: aliases if unfiltered
    cam = frame_tile(V, 256, 256, margin=0.0)
    out = render_tiles(V.float(), faces, uv, tex, cam, 256, 256)
    reference = F.avg_pool2d(tex[None], 4)  # the texture resampled to the render grid
    assert torch.allclose(out.alpha, torch.ones_like(out.alpha), atol=1e-5)
    assert psnr(out.image, reference) > 35.0
    aliased = render_tiles(V.float(), faces, uv, tex, cam, 256, 256, filter_mode="linear")
    assert psnr(aliased.image, reference) < psnr(out.image, reference) - 5.0


def reference_ids(P: np.ndarray, faces: np.ndarray, H: int, W: int):
    """Slow point-in-triangle test per pixel; -2 marks centres within 1e-7 of an edge."""
    out = np.full((H, W), -1, dtype=np.int64)
    for r in range(H):
        for c in range(W):
            p = np.array([c + 0.5, r + 0.5])
            for f, (i, j, k) in enumerate(faces):
                a, b, d = P[i], P[j], P[k]
                area = (b[0] - a[0]) * (d[1] - a[1]) - (b[1] - a[1]) * (d[0] - a[0])
                w = []
                for u, v in ((b, d), (d, a), (a, b)):
                    w.append(((u[0] - p[0]) * (v[1] - p[1]) - (u[1] - p[1]) * (v[0] - p[0])) / area)
                w = np.array(w)
                if w.min() > 1e-7:
                    out[r, c] = f
                elif w.min() > -1e-7:
                    out[r, c] = -2
    return out


def test_id_map_matches_point_in_triangle_reference():
    V, faces, _ = grid_mesh(5)
    jitter = 0.06 * torch.rand(V.shape, generator=torch.Generator().manual_seed(3), dtype=V.dtype)
    V = deform(V, 0.05) + jitter
    assert bool((signed_areas(V, faces) > 0).all())
    cam = frame_tile(V, 30, 40, margin=0.05, phi=0.7)
    P = cam.to_pixels(V, 30, 40)[0]
    tri_id, bary = rasterize(P, faces, 30, 40)
    ref = reference_ids(P.numpy(), faces.numpy(), 30, 40)
    sure = ref != -2
    assert sure.sum() > 0.95 * ref.size
    assert np.array_equal(tri_id[0].numpy()[sure], ref[sure])
    inside = tri_id[0] >= 0
    assert torch.allclose(bary[0][inside].sum(-1), torch.ones(()).double())
    assert float(bary[0][inside].min()) >= -1e-9
    centres = interpolate(P, tri_id, bary, faces)[0][inside]  # positions interpolate exactly
    rows, cols = torch.nonzero(inside, as_tuple=True)
    expected = torch.stack((cols + 0.5, rows + 0.5), dim=1).double()
    assert torch.allclose(centres, expected, atol=1e-9)


def test_shared_edges_have_no_gaps_or_overlaps():
    V, faces, _ = grid_mesh(9)
    cam = frame_tile(V, 64, 64, margin=0.0)  # edges run exactly through pixel centres
    tri_id, _ = rasterize(cam.to_pixels(V, 64, 64), faces, 64, 64)
    assert int((tri_id < 0).sum()) == 0
    folded = torch.tensor([[[1.0, 1.0], [7.0, 1.0], [1.0, 7.0], [7.0, 7.0]]])
    overlap, _ = rasterize(folded, torch.tensor([[0, 1, 2], [0, 3, 2]]), 8, 8)
    assert int(overlap[0, 3, 2]) == 1 and int(overlap[0, 1, 5]) == 0  # largest index wins


def test_rasterize_gradient_and_texture_gradcheck():
    P = torch.tensor([[[1.2, 1.1], [6.7, 2.3], [2.5, 6.9]]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2]])
    tri_id, _ = rasterize(P, faces, 8, 8)
    P.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda q: barycentrics(q, faces, tri_id), (P,))
    tex = torch.rand(1, 2, 5, 6, dtype=torch.float64, requires_grad=True)
    uv = (0.1 + 0.8 * torch.rand(1, 3, 4, 2, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t, q: texture(t, q, filter_mode="linear"), (tex, uv))
    lod = torch.full((1, 3, 4), 0.6, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda t: texture(t, uv.detach(), lod=lod), (tex,))


def test_greyscale_and_rgb_batch_of_two_cameras(meshes):
    V, faces, uv = meshes["deformed"].float(), meshes["faces"], meshes["uv"]
    cams = frame_tile(V, 64, 96, margin=0.1, phi=torch.zeros(2))
    cams = random_similarity(cams, torch.Generator().manual_seed(0), max_translation=0.05)
    again = random_similarity(
        frame_tile(V, 64, 96, margin=0.1, phi=torch.zeros(2)),
        torch.Generator().manual_seed(0),
        max_translation=0.05,
    )
    assert torch.equal(cams.phi, again.phi) and torch.equal(cams.translation, again.translation)
    bg = torch.tensor([[0.0, 0.5, 1.0], [1.0, 0.25, 0.0]])
    rgb = render_tiles(V, faces, uv, smooth_texture(3, 128), cams, 64, 96, background=bg)
    grey = render_tiles(V, faces, uv, smooth_texture(1, 128)[None].expand(2, -1, -1, -1),
                        cams, 64, 96, background=bg[:, :1])
    assert rgb.image.shape == (2, 3, 64, 96) and grey.image.shape == (2, 1, 64, 96)
    assert rgb.alpha.shape == (2, 1, 64, 96) and rgb.image.dtype == torch.float32
    assert torch.equal(rgb.alpha, grey.alpha)
    assert not torch.allclose(rgb.alpha[0], rgb.alpha[1])  # different cameras
    assert torch.allclose(rgb.image[:, :, 0, 0], bg)  # corners show the background
    assert 0.0 <= float(rgb.image.min()) and float(rgb.image.max()) <= 1.0
    per_item = rgb.alpha.sum(dim=(1, 2, 3)) / cams.pixels_per_unit(64, 96) ** 2
    assert torch.allclose(per_item, torch.full((2,), float(shoelace(meshes["deformed"][
        meshes["loop"]]))), rtol=5e-3)


def test_boundary_edges_of_grid(meshes):
    edges, face = boundary_edges(meshes["faces"])
    assert edges.shape == (4 * 20, 2) and face.shape == (80,)
    loop = meshes["loop"].tolist()
    succ = {loop[i]: loop[(i + 1) % len(loop)] for i in range(len(loop))}
    assert all(succ[int(a)] == int(b) for a, b in edges)  # CCW, interior on the left


def _bad_calls(meshes):
    V, faces, uv = meshes["square"], meshes["faces"], meshes["uv"]
    cam = frame_tile(V, 32, 32)
    tex = torch.ones(1, 4, 4)
    nan_V = V.clone()
    nan_V[5, 0] = float("nan")
    big = faces.clone()
    big[0, 0] = V.shape[0]
    return {
        "vertex shape": lambda: render_tiles(V[:, :1], faces, uv, tex, cam, 32, 32),
        "non-finite": lambda: render_tiles(nan_V, faces, uv, tex, cam, 32, 32),
        "faces range": lambda: render_tiles(V, big, uv, tex, cam, 32, 32),
        "faces dtype": lambda: rasterize(V, faces.double(), 32, 32),
        "faces shape": lambda: rasterize(V, faces[:, :2], 32, 32),
        "texture rank": lambda: render_tiles(V, faces, uv, torch.ones(4, 4), cam, 32, 32),
        "uv shape": lambda: render_tiles(V, faces, uv[:-1], tex, cam, 32, 32),
        "height": lambda: rasterize(V, faces, 0, 32),
        "backend": lambda: rasterize(V, faces, 32, 32, backend="opengl"),
        "background": lambda: render_tiles(V, faces, uv, tex, cam, 32, 32, torch.ones(2)),
        "camera": lambda: Camera(torch.zeros(2), torch.ones(3), torch.zeros(2, 2)),
        "uv map": lambda: texture(torch.ones(1, 1, 4, 4), torch.zeros(1, 4, 4)),
    }


@pytest.mark.parametrize(
    "case",
    ["vertex shape", "non-finite", "faces range", "faces dtype", "faces shape",
     "texture rank", "uv shape", "height", "backend", "background", "camera", "uv map"],
)
def test_bad_input_raises_value_error(meshes, case):
    with pytest.raises(ValueError, match="expected"):
        _bad_calls(meshes)[case]()


@pytest.mark.gpu
@pytest.mark.skipif(not nvdiffrast_available(), reason="needs nvdiffrast and CUDA")
def test_nvdiffrast_backend_matches_torch(meshes):
    V, faces, uv = meshes["deformed"].float().cuda(), meshes["faces"].cuda(), meshes["uv"].cuda()
    cam = frame_tile(V, 128, 128, margin=0.1, phi=0.4)
    tex = smooth_texture(1, 256).cuda()
    a = render_tiles(V, faces, uv, tex, cam, 128, 128, backend="torch")
    b = render_tiles(V, faces, uv, tex, cam, 128, 128, backend="nvdiffrast")
    assert float((a.tri_id == b.tri_id).float().mean()) > 0.995
    assert float((a.image - b.image).abs().mean()) < 1e-3
