"""Pillar encoder against a brute-force Python loop over pillars."""

import numpy as np
import pytest
import torch

from simvis.detect import DetectorConfig, PillarEncoder
from simvis.detect.pillars import cap_points

pytestmark = pytest.mark.usefixtures("one_torch_thread")


SMALL = dict(point_range=(-8.0, -4.0, -1.0, 8.0, 4.0, 3.0), pillar_size=(0.5, 0.5), vfe_channels=8)


def _encoder(cap: int) -> PillarEncoder:
    torch.manual_seed(0)
    enc = PillarEncoder(DetectorConfig(**SMALL, max_points_per_pillar=cap, backbone_strides=(2, 2, 2)))
    with torch.no_grad():  # non-trivial BN statistics, so a wrong normalisation shows
        enc.norm.running_mean.uniform_(-1, 1)
        enc.norm.running_var.uniform_(0.5, 2)
        enc.norm.weight.uniform_(0.5, 1.5)
        enc.norm.bias.uniform_(-0.5, 0.5)
    return enc.eval()


def _clouds(rng, n_frames=2):
    out = []
    for _ in range(n_frames):
        # clustered points so that pillars hold several points, plus some outside the range (dropped)
        centres = rng.uniform([-8, -4, -1], [8, 4, 3], (15, 3))
        p = centres[rng.integers(0, 15, 400)] + rng.normal(0, 0.3, (400, 3))
        out.append(torch.from_numpy(p.astype(np.float32)))
    return out


def _brute_force(enc: PillarEncoder, clouds, keep_masks=None) -> torch.Tensor:
    cfg = enc.config
    x0, y0, z0, x1, y1, z1 = cfg.point_range
    vx, vy = cfg.pillar_size
    nx, ny = cfg.grid_size
    canvas = torch.zeros(len(clouds), cfg.vfe_channels, ny, nx)
    for b, cloud in enumerate(clouds):
        pillars: dict[tuple[int, int], list[int]] = {}
        for i, (x, y, z) in enumerate(cloud.tolist()):
            if x0 <= x < x1 and y0 <= y < y1 and z0 <= z < z1:
                pillars.setdefault((int(np.floor((x - x0) / vx)), int(np.floor((y - y0) / vy))), []).append(i)
        for (ix, iy), idx in pillars.items():
            if keep_masks is not None:
                idx = [i for i in idx if keep_masks[b][i]]
            p = cloud[idx].double()
            mean = p.mean(0)
            centre = torch.tensor([(ix + 0.5) * vx + x0, (iy + 0.5) * vy + y0, 0.5 * (z0 + z1)], dtype=torch.float64)
            feats = torch.cat([p, p - mean, p - centre], 1)
            w = enc.linear.weight.double()
            h = feats @ w.T
            bn = enc.norm
            h = (h - bn.running_mean.double()) / torch.sqrt(bn.running_var.double() + bn.eps)
            h = torch.relu(h * bn.weight.double() + bn.bias.double())
            canvas[b, :, iy, ix] = h.max(0).values.float()
    return canvas


def test_scatter_matches_brute_force_loop():
    rng = np.random.default_rng(1)
    enc = _encoder(cap=0)
    clouds = _clouds(rng)
    with torch.no_grad():
        out = enc(clouds)
    ref = _brute_force(enc, clouds)
    assert out.shape == ref.shape == (2, 8, 16, 32)
    assert (ref.abs().sum(1) > 0).sum() > 20  # many occupied pillars
    torch.testing.assert_close(out, ref, atol=1e-4, rtol=1e-4)


def test_empty_and_out_of_range_clouds_give_zero_canvas():
    enc = _encoder(cap=0)
    far = torch.tensor([[100.0, 0.0, 0.0], [0.0, 0.0, 50.0]])
    with torch.no_grad():
        out = enc([torch.zeros(0, 3), far])
    assert out.shape == (2, 8, 16, 32) and float(out.abs().sum()) == 0.0


def test_point_cap_keeps_at_most_cap_points_per_pillar_deterministically():
    inverse = torch.tensor([0, 1, 0, 0, 2, 0, 1, 0, 0])
    counts = torch.bincount(inverse)
    keep = cap_points(inverse, counts, 3)
    assert torch.equal(torch.bincount(inverse[keep], minlength=3), torch.tensor([3, 2, 1]))
    assert torch.equal(keep, cap_points(inverse, counts, 3))  # inference: the same subset every time


@pytest.mark.parametrize("cap", [3])
def test_capped_encoder_equals_brute_force_on_the_kept_points(cap):
    rng = np.random.default_rng(2)
    enc = _encoder(cap=cap)
    clouds = _clouds(rng, 1)
    with torch.no_grad():
        out = enc(clouds)
    # the kept points: recompute the same fixed subset the encoder uses
    from simvis.detect.pillars import pillar_indices

    pts, keys, _ = pillar_indices(clouds, enc.config)
    _, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
    keep = cap_points(inverse, counts, cap)
    kept = {tuple(p) for p in pts[keep].tolist()}
    mask = [[tuple(p) in kept for p in clouds[0].tolist()]]
    ref = _brute_force(enc, clouds, mask)
    uncapped = _brute_force(enc, clouds)
    assert not torch.allclose(ref, uncapped)  # the cap really dropped points
    torch.testing.assert_close(out, ref, atol=1e-4, rtol=1e-4)
