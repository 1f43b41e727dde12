"""Detector model: config switch, target/decode round trip, a few training steps, resume, save/load/predict."""

import numpy as np
import pytest
import torch

from simvis.detect import Detector, DetectorConfig, PillarNet
from simvis.detect.decode import decode
from simvis.detect.synthetic import synthetic_frame
from simvis.detect.targets import frame_targets
from simvis.detect.training import Trainer, prepare_frames, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# a small grid and network so that the tests run in seconds
TINY = dict(
    point_range=(-25.6, -12.8, -1.0, 25.6, 12.8, 4.0), pillar_size=(0.4, 0.4), vfe_channels=16,
    backbone_layers=(1, 1, 1), backbone_channels=(16, 24, 32), upsample_channels=(16, 16, 16),
    head_channels=24, head_hidden=16,
)


def _frames(n, seed=0):
    rng = np.random.default_rng(seed)
    return [synthetic_frame(rng, 8, extent=24.0, ground_points=1500) for _ in range(n)]


def test_vis_head_switch_changes_nothing_else():
    torch.manual_seed(3)
    with_head = PillarNet(DetectorConfig(vis_head=True))
    torch.manual_seed(3)
    without = PillarNet(DetectorConfig(vis_head=False))
    a, b = with_head.state_dict(), without.state_dict()
    extra = sorted(set(a) - set(b))
    assert extra and all(k.startswith("head.heads.vis.") for k in extra)
    assert set(b) <= set(a)
    for k in b:  # same shapes and the same initial weights for the same seed
        assert torch.equal(a[k], b[k]), k
    n_vis = sum(v.numel() for k, v in a.items() if k in extra)
    n_all = sum(p.numel() for p in with_head.parameters())
    assert n_vis < 0.01 * n_all  # one small per-cell MLP


def test_config_rejects_bad_values_by_name():
    with pytest.raises(ValueError, match="pillar_size"):
        DetectorConfig(pillar_size=(0.4, 0.0))
    with pytest.raises(ValueError, match="divisible"):
        DetectorConfig(point_range=(-32.0, -14.4, -1.0, 64.0, 14.0, 4.0))
    with pytest.raises(ValueError, match="unknown keys"):
        DetectorConfig.from_dict({"nope": 1})
    c = DetectorConfig(vis_head=False)
    assert DetectorConfig.from_dict(c.to_dict()) == c


def test_targets_decode_round_trip():
    """Encoding ground-truth boxes as head maps and decoding them gives the boxes back."""
    cfg = DetectorConfig(**TINY, score_threshold=0.5)
    boxes = np.array([[5.3, 1.7, 0.8, 4.6, 1.9, 1.6, 0.1], [-12.1, -6.2, 1.9, 12.0, 2.5, 3.8, -0.05],
                      [15.9, 8.3, 0.75, 2.2, 0.8, 1.5, 3.0]])
    labels = np.array([0, 1, 2])
    vis = np.array([0.9, 0.35, 1.0])
    t = frame_targets(boxes, labels, cfg, {"visibility": vis})
    nx, ny = cfg.out_size
    hm = t["hm"]
    logits = torch.from_numpy(np.log(np.clip(hm, 1e-6, 1 - 1e-6) / (1 - np.clip(hm, 1e-6, 1 - 1e-6))))[None]
    preds = {"hm": logits}
    for name, ch in cfg.all_heads.items():
        m = np.zeros((ch, ny * nx), np.float32)
        m[:, t["ind"]] = t[name].T
        if name == "vis":  # raw logit; decode applies the sigmoid
            m = np.log(np.clip(m, 1e-6, 1 - 1e-6) / (1 - np.clip(m, 1e-6, 1 - 1e-6)))
        preds[name] = torch.from_numpy(m.reshape(1, ch, ny, nx))
    out = decode(preds, cfg)[0]
    assert len(out["boxes"]) == 3
    order = np.argsort(out["labels"])
    np.testing.assert_allclose(out["boxes"][order][:, :6], boxes[:, :6], atol=1e-4)
    np.testing.assert_allclose(np.sin(out["boxes"][order][:, 6] - boxes[:, 6]), 0, atol=1e-4)
    np.testing.assert_array_equal(out["labels"][order], labels)
    np.testing.assert_allclose(out["visibility"][order], vis, atol=1e-4)
    assert np.all(out["scores"] > 0.99)


def test_a_few_training_steps_lower_the_loss_on_a_tiny_fixed_set():
    torch.manual_seed(0)
    cfg = DetectorConfig(**TINY)
    frames = prepare_frames(_frames(2), cfg)
    tr = Trainer(cfg, frames, iters=25, batch_size=2, lr=3e-3, flip=False, max_rotation=0.0)
    for _ in range(25):
        tr.step()
    first = tr.history[0]
    last = tr.history[-5:]
    assert np.mean([h["loss"] for h in last]) < 0.6 * first["loss"]
    assert np.mean([h["hm"] for h in last]) < first["hm"]
    assert np.mean([h["vis"] for h in last]) < first["vis"]


def test_resume_continues_exactly():
    cfg = DetectorConfig(**TINY)
    frames = prepare_frames(_frames(3, seed=1), cfg)
    straight = Trainer(cfg, frames, iters=4, batch_size=2, seed=5)
    for _ in range(4):
        straight.step()
    first = Trainer(cfg, frames, iters=4, batch_size=2, seed=5)
    for _ in range(2):
        first.step()
    state = first.state_dict()
    resumed = Trainer(cfg, frames, iters=4, batch_size=2, seed=99)  # different seed: state must override it
    resumed.load_state_dict(state)
    for _ in range(2):
        resumed.step()
    a, b = straight.detector.model.state_dict(), resumed.detector.model.state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k], msg=k)
    assert [h["loss"] for h in straight.history] == pytest.approx([h["loss"] for h in resumed.history])


def test_train_stops_at_the_time_budget_and_resumes_exactly(tmp_path):
    cfg = DetectorConfig(**TINY)
    frames = prepare_frames(_frames(3, seed=2), cfg)
    straight = train(cfg, frames, iters=4, batch_size=2, seed=5)
    assert not straight.truncated and straight.trainer.step_count == 4
    ckpt = tmp_path / "ckpt.pt"
    cut = train(cfg, frames, iters=4, batch_size=2, seed=5, checkpoint=ckpt, ckpt_every=1, max_minutes=1e-9)
    assert cut.truncated and cut.trainer.step_count == 1 and ckpt.is_file()
    done = train(cfg, frames, iters=4, batch_size=2, seed=5, checkpoint=ckpt, resume=True)
    assert not done.truncated and done.trainer.step_count == 4 and done.elapsed_s >= cut.elapsed_s
    a, b = straight.detector.model.state_dict(), done.detector.model.state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k], msg=k)
    with pytest.raises(ValueError, match="ckpt_every"):
        train(cfg, frames, iters=4, ckpt_every=0)


def test_save_load_predict_round_trip(tmp_path):
    torch.manual_seed(0)
    cfg = DetectorConfig(**TINY, score_threshold=0.0, top_k=20)
    frames = prepare_frames(_frames(2), cfg)
    tr = Trainer(cfg, frames, iters=3, batch_size=2)
    for _ in range(3):
        tr.step()
    det = tr.detector
    path = tmp_path / "sub" / "det.pt"
    det.save(path)
    assert path.is_file() and not list(path.parent.glob("*.tmp"))
    det2 = Detector.load(path)
    assert det2.config == cfg
    pts = frames[0].points
    a, b = det.predict(pts), det2.predict(pts)
    assert set(a) == {"boxes", "labels", "scores", "visibility"}
    assert a["boxes"].shape == (20, 7) and a["labels"].shape == a["scores"].shape == a["visibility"].shape == (20,)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert np.all((a["visibility"] >= 0) & (a["visibility"] <= 1))
    assert np.all(np.diff(a["scores"]) <= 0)


def test_model_without_head_uses_the_algorithm_and_bad_points_are_named():
    torch.manual_seed(0)
    det = Detector(DetectorConfig(**TINY, vis_head=False, score_threshold=0.0, top_k=5))
    pts = _frames(1)[0]["points"]
    out = det.predict(pts)
    assert out["visibility"].shape == (5,) and np.all((out["visibility"] >= 0) & (out["visibility"] <= 1))
    assert "visibility" not in det.predict(pts, visibility="none")
    with pytest.raises(ValueError, match="without the visibility head"):
        det.predict(pts, visibility="head")
    bad = pts.copy()
    bad[7, 2] = np.nan
    with pytest.raises(ValueError, match="row 7.*'z'"):
        det.predict(bad)
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        det.predict(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="no such file"):
        Detector.load("/nonexistent/det.pt")


def test_frames_without_objects_train_and_predict():
    cfg = DetectorConfig(**TINY, score_threshold=0.99)
    empty = {"points": np.array([[1.0, 2.0, 0.0], [3.0, -1.0, 0.1]], np.float32), "boxes": np.zeros((0, 7)),
             "labels": np.zeros(0, np.int64), "visibility": np.zeros(0), "num_points": np.zeros(0, np.int64)}
    t = frame_targets(np.zeros((0, 7)), np.zeros(0, np.int64), cfg, {"visibility": np.zeros(0)})
    assert t["vis"].shape == (0, 1) and t["dim"].shape == (0, 3) and t["hm"].max() == 0
    frames = prepare_frames([empty, *_frames(1)], cfg)
    tr = Trainer(cfg, frames, iters=2, batch_size=2)
    tr.step()
    assert np.isfinite(tr.history[-1]["loss"])
    out = tr.detector.predict(np.zeros((0, 3)))
    assert out["boxes"].shape == (0, 7) and out["visibility"].shape == (0,)


def test_vis_bce_term_keeps_a_gradient_where_the_sigmoid_saturates():
    from simvis.detect.targets import detection_loss

    cfg = DetectorConfig(**TINY)
    nx, ny = cfg.out_size
    boxes = np.array([[5.3, 1.7, 0.8, 4.6, 1.9, 1.6, 0.1]])
    t = frame_targets(boxes, np.array([0]), cfg, {"visibility": np.array([0.2])})
    from simvis.detect.targets import collate_targets

    targets = collate_targets([t], cfg)
    grads = {}
    for w in (0.0, 1.0):
        c = cfg.replace(loss_weights={**cfg.loss_weights, "vis_bce": w})
        preds = {"hm": torch.zeros(1, 3, ny, nx)}
        preds.update({k: torch.zeros(1, ch, ny, nx) for k, ch in c.all_heads.items()})
        preds["vis"] = torch.full((1, 1, ny, nx), 12.0, requires_grad=True)  # sigmoid ~ 1: "fully visible"
        total, parts = detection_loss(preds, targets, c)
        total.backward()
        grads[w] = float(preds["vis"].grad.abs().sum())
        assert ("vis_bce" in parts) == (w > 0)
        assert parts["vis"] == pytest.approx(0.8, abs=1e-4)
    assert grads[0.0] < 1e-4  # L1 through a saturated sigmoid: no signal
    assert grads[1.0] == pytest.approx(0.8, abs=1e-3)  # BCE: sigmoid(z) - v


def test_vis_occlusion_weight_weights_partly_hidden_objects_by_hand():
    """Two objects, visibility 0.2 and 1.0, the head saying 1.0 for both: unweighted the L1 is (0.8 + 0) / 2;
    with vis_occlusion_weight 3 the weights are 1 + 3 * 0.8 = 3.4 and 1, so (3.4 * 0.8 + 0) / 4.4."""
    from simvis.detect.targets import collate_targets, detection_loss

    cfg = DetectorConfig(**TINY)
    nx, ny = cfg.out_size
    boxes = np.array([[5.3, 1.7, 0.8, 4.6, 1.9, 1.6, 0.1], [12.1, -3.3, 0.8, 4.6, 1.9, 1.6, 0.0]])
    targets = collate_targets([frame_targets(boxes, np.array([0, 0]), cfg, {"visibility": np.array([0.2, 1.0])})],
                              cfg)
    preds = {"hm": torch.zeros(1, 3, ny, nx), **{k: torch.zeros(1, ch, ny, nx) for k, ch in cfg.all_heads.items()}}
    preds["vis"] = torch.full((1, 1, ny, nx), 30.0)  # sigmoid = 1.0 to float32
    for weight, expected in ((0.0, 0.4), (3.0, 3.4 * 0.8 / 4.4)):
        c = cfg.replace(vis_occlusion_weight=weight)
        assert detection_loss(preds, targets, c)[1]["vis"] == pytest.approx(expected, abs=1e-5)
    with pytest.raises(ValueError, match="vis_occlusion_weight: -1"):
        cfg.replace(vis_occlusion_weight=-1.0)
