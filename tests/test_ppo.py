"""PPO runs: typed config, train/load/predict/save, atomic checkpoints, learning curve, resume after Ctrl-C, study."""

import json
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from agents import study
from agents.ppo import (
    PPOConfig,
    PPOPolicy,
    PPORun,
    TrainingInterrupted,
    check_train_seed,
    env_config,
    latest_checkpoint,
    make_env,
    make_train_env,
    read_curve,
    resume_point,
    summarize_runs,
)
from agents.reward import RewardConfig

ENV = "simvis/merge-v0"
SMALL = dict(env_id=ENV, visibility="on", perception="occluded", seed=3, n_steps=32, batch_size=32, n_epochs=1,
             net_arch=(16, 16), checkpoint_every=64, eval_every=64, eval_episodes=1,
             env_extra=study.SCENARIO_CONFIG.get(ENV, {}))  # the study's env config, so the run serves its arms


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("ppo") / "run"
    cfg = PPOConfig(**SMALL, steps=128, n_envs=2, vec_backend="subproc")
    run = PPORun.train(cfg, d, progress=False)
    assert run.trained_steps == 128
    return d


def test_train_saves_model_config_checkpoints_and_curve(run_dir):
    raw = json.loads((run_dir / "config.json").read_text())
    cfg = PPOConfig.from_dict(raw["ppo_config"])
    assert cfg.env_id == ENV and cfg.seed == 3 and cfg.visibility == "on" and cfg.n_envs == 2
    assert raw["env_config"]["visibility_feature"] == "on" and raw["env_config"]["perception"] == "occluded"
    assert raw["trained_steps"] == 128 and len(raw["sessions"]) == 1 and raw["sessions"][0]["to_step"] == 128
    s = raw["sessions"][0]
    assert s["steps_per_s"] > 0 and s["eval_s"] > 0 and s["rollout_s"] > 0
    assert s["rollout_s"] + s["eval_s"] <= s["wall_s"] + 0.1, s  # evaluations are not counted as rollouts
    assert len(s["env_config_digest"]) == 12 and "git_head" in s  # what the session trained on, beyond config.json
    assert (run_dir / "model.zip").exists() and latest_checkpoint(run_dir)[1] == 128
    assert {p.name for p in (run_dir / "checkpoints").glob("*.zip")} >= {"ppo_64.zip", "ppo_128.zip"}
    assert [r["step"] for r in read_curve(run_dir / "curve.csv")] == [0, 64, 128]
    assert (run_dir / "curve.png").stat().st_size > 1000
    assert list((run_dir / "tb").rglob("events.out.tfevents.*")), "no TensorBoard log"
    assert not list(run_dir.rglob(".*.tmp*")), "a temporary file was left behind"


def test_load_predicts_deterministically_in_the_action_space(run_dir):
    run = PPORun.load(run_dir)
    env = make_train_env(run.config, monitor=False)
    obs, _ = env.reset(seed=0)
    a = run.predict(obs)
    assert env.action_space.contains(a) and all(run.predict(obs) == a for _ in range(3))
    with pytest.raises(ValueError, match="observation of shape"):
        run.predict(np.zeros((2, 2)))
    saved = run.save(run_dir / "copy.zip")
    assert saved.stat().st_size > 0


def test_policy_of_the_study_acts_like_the_run(run_dir):
    run, pol = PPORun.load(run_dir), PPOPolicy(run_dir)
    env = make_env(ENV, env_config(ENV, "on", "occluded", SMALL["env_extra"]))  # what the study evaluates on
    obs, _ = env.reset(seed=1)
    pol.reset()
    for _ in range(3):
        assert pol(obs) == run.predict(obs)
        obs, *_ = env.step(pol(obs))


class _CtrlC(BaseCallback):
    """Raises KeyboardInterrupt (what SIGINT raises in the main thread) once ``at`` steps are reached."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.at:
            raise KeyboardInterrupt
        return True


def test_resume_after_interrupt_continues_steps_and_curve(tmp_path):
    d = tmp_path / "run"
    cfg = PPOConfig(**SMALL, steps=192, n_envs=1)
    with pytest.raises(TrainingInterrupted, match=r"^interrupted at step 80; rerun with --resume$") as e:
        PPORun.train(cfg, d, progress=False, callbacks=[_CtrlC(80)])
    assert e.value.step == 80 and latest_checkpoint(d)[1] == 80
    first = read_curve(d / "curve.csv")
    assert [r["step"] for r in first] == [0, 64]
    assert not (d / "model.zip").exists()
    with pytest.raises(ValueError, match="already holds checkpoints"):
        PPORun.train(cfg, d, progress=False)
    with pytest.raises(ValueError, match="gamma differs"):
        PPORun.train(cfg.replace(gamma=0.9), d, resume=True, progress=False)
    run = PPORun.train(cfg, d, resume=True, progress=False)
    assert run.trained_steps == 208  # 80 + whole rollouts of 32 up to >= 192
    curve = read_curve(d / "curve.csv")
    steps = [r["step"] for r in curve]
    assert steps[:2] == [0, 64] and curve[:2] == first, "resume rewrote the earlier curve"
    # Evaluations happen between rollouts (after the policy's update): resumed at 80, the rollouts start at 112,
    # 144, 176, so the point due at 128 is made at 144; 192 falls in the last rollout, whose end (208) is evaluated.
    assert steps == [0, 64, 144, 208]
    raw = json.loads((d / "config.json").read_text())
    assert [(s["from_step"], s["to_step"], s["interrupted"]) for s in raw["sessions"]] == [(0, 80, True), (80, 208, False)]
    assert curve[-1]["train_wall_s"] >= curve[1]["train_wall_s"]


def test_an_evaluation_cut_by_an_interrupt_is_made_on_resume(tmp_path, monkeypatch):
    """Ctrl-C during the evaluation at 64 (its checkpoint is saved just before it): the resumed run starts from
    that checkpoint and makes the missing point first, instead of waiting for the next one (the intersection grid
    lost its 35,840 point this way)."""
    d = tmp_path / "run"
    cfg = PPOConfig(**SMALL, steps=128, n_envs=1)
    real = PPORun.evaluate_now

    def cut_at_64(self, model, step, logger):
        if step == 64:
            raise KeyboardInterrupt
        return real(self, model, step, logger)

    monkeypatch.setattr(PPORun, "evaluate_now", cut_at_64)
    with pytest.raises(TrainingInterrupted):
        PPORun.train(cfg, d, progress=False)
    assert [r["step"] for r in read_curve(d / "curve.csv")] == [0] and latest_checkpoint(d)[1] == 64
    monkeypatch.setattr(PPORun, "evaluate_now", real)
    run = PPORun.train(cfg, d, resume=True, progress=False)
    assert run.trained_steps == 128
    assert [r["step"] for r in read_curve(d / "curve.csv")] == [0, 64, 128]


def test_resume_in_a_fresh_clone_continues_from_the_committed_model(run_dir, tmp_path):
    """Checkpoints are not committed: a clone holds config.json, curve.csv and model.zip only."""
    import shutil

    clone = tmp_path / "clone"
    clone.mkdir()
    for name in ("config.json", "curve.csv", "model.zip"):
        shutil.copy(run_dir / name, clone / name)
    raw = json.loads((clone / "config.json").read_text())
    (clone / "config.json").write_text(json.dumps({**raw, "trained_steps": 160}))  # copied mid-session: ahead
    assert latest_checkpoint(clone) is None and resume_point(clone) == (clone / "model.zip", 128)
    cfg = PPOConfig(**SMALL, steps=192, n_envs=1)
    with pytest.raises(ValueError, match="gamma differs"):
        PPORun.train(cfg.replace(gamma=0.9), clone, resume=True, progress=False)
    run = PPORun.train(cfg.replace(eval_episodes=2), clone, resume=True, progress=False)  # more held-out seeds
    assert run.trained_steps == 192
    curve = read_curve(clone / "curve.csv")
    assert [r["step"] for r in curve] == [0, 64, 128, 192]
    last = json.loads((clone / "config.json").read_text())["sessions"][-1]
    assert (last["from_step"], last["to_step"]) == (128, 192)
    assert last["eval_s"] > 0, last  # its one evaluation is the final point, made after the last rollout
    assert [r["episodes"] for r in curve] == [1, 1, 1, 2], "each point keeps its own episode count"
    raw = json.loads((clone / "config.json").read_text())
    assert [(s["from_step"], s["to_step"]) for s in raw["sessions"]] == [(0, 128), (128, 192)]


def test_progress_bar_is_sane_below_one_rollout(tmp_path, capsys):
    cfg = PPOConfig(**{**SMALL, "eval_every": 0}, steps=10, n_envs=1)
    run = PPORun.train(cfg, tmp_path / "run", progress=True)
    err = capsys.readouterr().err
    assert run.trained_steps == 32
    assert "32/32" in err and "(whole rollouts of 32)" in err and "/10 " not in err


def test_ppo_arm_in_the_study(run_dir):
    arm = study.Arm(ENV, "ppo", "on", "occluded", (str(run_dir),))
    rows = study.run_jobs(study.make_jobs([arm], 1, 1), backend="serial", progress=False)
    assert len(rows) == 1 and rows[0]["arm"] == "ppo|vis=on|occluded" and rows[0]["steps"] >= 1
    wrong = study.Arm(ENV, "ppo", "off", "occluded", (str(run_dir),))
    with pytest.raises(ValueError, match="trained with visibility"):
        study.run_jobs(study.make_jobs([wrong], 1, 1), backend="serial", progress=False)


def test_study_part_records_each_ppo_run_with_its_steps_and_model_digest(run_dir):
    """A grid trained in rungs replaces model.zip under the same directory: the part says which model it saw."""
    import hashlib

    from agents.study.parts import part_record

    arm = study.Arm(ENV, "ppo", "on", "occluded", (str(run_dir),))
    rec = part_record({}, [arm, study.Arm(ENV, "idm-mobil", "off", "occluded")], [1], 1, ["x"])
    steps = json.loads((run_dir / "config.json").read_text())["trained_steps"]
    digest = hashlib.sha256((run_dir / "model.zip").read_bytes()).hexdigest()
    assert rec["ppo_runs"] == [{"arm": f"{ENV} ppo|vis=on|occluded", "run": str(run_dir), "trained_steps": steps,
                                "model": "model.zip", "model_steps": steps, "model_sha256": digest}]


@pytest.mark.parametrize("change, message", [
    ({"gamma": 1.5}, r"PPOConfig.gamma must be a number in \(0, 1\], got 1.5"),
    ({"visibility": "maybe"}, r"PPOConfig.visibility must be one of .*got 'maybe'"),
    ({"seed": 5000}, r"PPOConfig.seed must be an integer in \[0, 1000\), got 5000"),
    ({"steps": 0}, r"PPOConfig.steps must be an integer >= 1, got 0"),
    ({"n_envs": 1.5}, r"PPOConfig.n_envs must be an integer >= 1, got 1.5"),
    ({"net_arch": (64, 0)}, r"PPOConfig.net_arch must be a non-empty sequence of positive integers, got \(64, 0\)"),
    ({"env_id": "highway-v0"}, r"PPOConfig.env_id must be a simvis env id"),
    ({"vec_backend": "ray"}, r"PPOConfig.vec_backend must be one of"),
    ({"batch_size": 1024}, r"PPOConfig.batch_size must be <= n_steps \* n_envs = 256, got 1024"),
    ({"reward": {"collision_penalty": -1}}, r"RewardConfig.collision_penalty must be >= 0, got -1"),
    ({"reward": {"crash": 1}}, r"RewardConfig: unknown key\(s\) \['crash'\]"),
])
def test_bad_config_names_the_field_and_value(change, message):
    with pytest.raises(ValueError, match=message):
        PPOConfig(**change)


def test_config_round_trip_and_frozen():
    cfg = PPOConfig(env_id="simvis/intersection-v0", reward=RewardConfig(collision_penalty=30.0), net_arch=[32])
    assert PPOConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert cfg.net_arch == (32,) and cfg.name == "intersection-v0-on-occluded-s0"
    with pytest.raises(AttributeError):
        cfg.gamma = 0.5
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['lr'\]"):
        PPOConfig.from_dict({"lr": 1e-3})
    with pytest.raises(ValueError, match="training seed"):
        check_train_seed(5000)


def test_summary_table_with_a_rule_planner_reference(run_dir, tmp_path):
    s = summarize_runs(run_dir.parent, out=tmp_path, reference="idm-mobil")
    md = (tmp_path / "summary.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| merge-v0 | vis=on occluded | 3 |")]
    assert [line.split("|")[4].strip() for line in rows] == ["0", "64", "128"]
    episodes = {line.split("|")[5].strip() for line in rows}  # each point's own episode count
    assert len(episodes) == 1 and f"Evaluation: {episodes.pop()} held-out episodes per point" in md
    assert "| idm-mobil | merge-v0 | occluded | 1 |" in md and len(s["reference"]) == 1
    assert (tmp_path / "curves-merge-v0.png").stat().st_size > 1000
    # two trained evaluations per run: too few for the plateau check, which says so
    (plateau,) = s["plateau"].values()
    assert plateau["flat"] is None and "not yet: run 0 has 2 trained evaluations, fewer than 2 x 3" in md
    with pytest.raises(ValueError, match=f"no PPO runs .* under {tmp_path.resolve()}"):
        summarize_runs(tmp_path)


def test_policy_stacks_frames_like_training(tmp_path):
    cfg = PPOConfig(**{**SMALL, "eval_every": 0}, steps=32, n_envs=1, frame_stack=2)
    run = PPORun.train(cfg, tmp_path / "run", progress=False)
    assert run.model.observation_space.shape[0] == 2
    env = make_env(ENV, env_config(ENV, "on", "occluded", SMALL["env_extra"]))
    twin = make_train_env(cfg, monitor=False)
    obs, _ = env.reset(seed=5)
    stacked, _ = twin.reset(seed=5)  # the training wrapper on the same episode
    pol = PPOPolicy(tmp_path / "run")
    pol.reset()
    for _ in range(3):
        a = pol(obs)
        assert a == run.predict(stacked)
        obs, *_ = env.step(a)
        stacked, *_ = twin.step(a)
    with pytest.raises(ValueError, match="observation of shape"):
        run.predict(obs)  # a single frame is not the model's input when frames are stacked


def test_collision_penalty_sweep_one_directory_per_penalty(run_dir, tmp_path):
    """The study's PPO Pareto sweep: each --ppo-dir holds one collision penalty; the non-default one becomes the
    arm's parameter (one family), and an arm is served only by runs trained with its penalty."""
    import shutil

    from agents.study import ppo_runs

    name = "merge-v0-on-occluded-s0"
    shutil.copytree(run_dir, tmp_path / "p10" / name)
    shutil.copytree(run_dir, tmp_path / "p3" / name)
    cfg_path = tmp_path / "p3" / name / "config.json"
    raw = json.loads(cfg_path.read_text())
    raw["ppo_config"]["reward"]["collision_penalty"] = 3.0  # stands for a run trained with penalty 3
    cfg_path.write_text(json.dumps(raw))
    roots = f"{tmp_path / 'p10'},{tmp_path / 'p3'}"
    arms = ppo_runs.ppo_arms(roots, [ENV], [("on", "occluded")], seeds=1, steps=0)
    assert [a.name for a in arms] == ["ppo|vis=on|occluded", "ppo|vis=on|occluded|collision_penalty=3"]
    assert len({a.family for a in arms}) == 1
    rows = study.run_jobs(study.make_jobs(arms[1:], 1, 1), backend="serial", progress=False)
    assert rows[0]["arm"] == "ppo|vis=on|occluded|collision_penalty=3"
    wrong = study.Arm(ENV, "ppo", "on", "occluded", arms[0].ppo_runs, params=(("collision_penalty", 3.0),))
    with pytest.raises(ValueError, match="trained with collision_penalty=10, the arm wants 3"):
        study.run_jobs(study.make_jobs([wrong], 1, 1), backend="serial", progress=False)
    with pytest.raises(ValueError, match="served by two directories"):
        ppo_runs.ppo_arms(f"{tmp_path / 'p10'},{tmp_path / 'p10'}", [ENV], [("on", "occluded")], seeds=1, steps=0)


def test_study_envs_keep_their_own_horizon_and_junction_speeds():
    """Every env truncates at its own configured ``duration`` and the arm's TimeLimit follows it (the occluded merge
    was once cut at 60 steps = 12 s whatever its duration); highway-env's merge, which never truncated, ends after
    its 60 s. Junction scenarios keep their slow target speeds (the left turn got the highway's 0..30 m/s)."""
    env = make_env("simvis/occluded-merge-v0", env_config("simvis/occluded-merge-v0", "off", "oracle",
                                                           {"duration": 30}))
    assert env.spec.max_episode_steps == 151  # 30 s at 5 Hz, highway-env's float clock: time >= 30 at step 151
    env.reset(seed=0)
    steps, done = 0, False
    while not done and steps < 200:
        _, _, term, trunc, info = env.step(0 if steps % 2 else 1)  # LANE_LEFT / IDLE
        steps, done = steps + 1, term or trunc
    assert steps > 60 or env.unwrapped.vehicle.crashed, steps  # never the old 60-step cap
    assert info["outcome"] in ("crash", "arrival") if steps < 151 else info["outcome"] == "timeout"
    env.close()
    merge = make_env("simvis/merge-v0", env_config("simvis/merge-v0", "off", "oracle"))
    assert merge.spec.max_episode_steps == 60 and merge.unwrapped.config["duration"] == 60
    merge.close()
    turn = make_env("simvis/left-turn-v0", env_config("simvis/left-turn-v0", "off", "oracle"))
    assert list(turn.unwrapped.config["action"]["target_speeds"]) == [0, 4.5, 9]
    turn.close()


def test_discounted_return_is_the_objective_ppo_maximises(run_dir):
    """gamma 1: the plain return; gamma 0: the first step's reward alone (stepped here by hand)."""
    from agents.ppo import evaluate, make_train_env, validation_seeds

    run = PPORun.load(run_dir)
    env = make_train_env(run.config, monitor=False)
    seeds = validation_seeds(2)
    one = evaluate(run.predict, env, seeds, gamma=1.0)
    assert one["mean_discounted_return"] == pytest.approx(one["mean_return"], abs=1e-12)
    first = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        first.append(float(env.step(run.predict(obs))[1]))
    assert evaluate(run.predict, env, seeds, gamma=0.0)["mean_discounted_return"] == pytest.approx(np.mean(first))
    half = evaluate(run.predict, env, seeds, gamma=0.5)["mean_discounted_return"]
    assert "mean_discounted_return" not in evaluate(run.predict, env, seeds[:1])
    env.close()
    assert half != one["mean_return"]


def test_evaluate_run_reproduces_the_curve_and_sets_the_guard(run_dir, capsys):
    """Without a guard the final model on its own held-out seeds is the curve's last point, to the digit; the
    script prints one row per run and guard and refuses a guard name it does not know."""
    from agents.ppo import evaluate_run

    cfg = PPOConfig.from_dict(json.loads((run_dir / "config.json").read_text())["ppo_config"])
    last = read_curve(run_dir / "curve.csv")[-1]
    plain = evaluate_run(run_dir, cfg.eval_episodes, None)
    for k in ("collision_rate", "arrival_rate", "mean_return", "mean_steps", "mean_speed"):
        assert plain[k] == pytest.approx(last[k], abs=1e-9), k
    guarded = evaluate_run(run_dir, 1, "IDLE")
    assert guarded["lane_change_guard"] == "IDLE" and guarded["trained_with_guard"] is None and guarded["episodes"] == 1
    import importlib.util

    spec = importlib.util.spec_from_file_location("evaluate_ppo", Path(__file__).parents[1] / "scripts" / "evaluate_ppo.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    with pytest.raises(SystemExit, match="--guards: expected"):
        script.main(["--runs", str(run_dir), "--guards", "none,BRAKE"])
    assert script.main(["--runs", str(run_dir), "--episodes", "1", "--guards", "none"]) == 0
    assert f"| {cfg.name} | 128 | none | 1 |" in capsys.readouterr().out
    # env_extra goes over the run's own env config: merge-v0 has no cut-out key, and the env says which
    with pytest.raises(ValueError, match="'hazard_probability'"):
        evaluate_run(run_dir, 1, None, {"hazard_probability": 0.5})
    same = evaluate_run(run_dir, cfg.eval_episodes, None, dict(cfg.env_extra))
    assert same["env_extra"] == cfg.env_extra and same["collision_rate"] == plain["collision_rate"]
    for bad, match in ((["--env-extra", "[1]"], "expected a JSON object"), (["--env-extra", "{"], "not JSON"),
                       (["--reference", "idm-mobil:sideways"], "visibility 'sideways'"),
                       (["--reference", "rrt"], "unknown planner 'rrt'")):
        with pytest.raises(SystemExit, match=match):
            script.main(["--runs", str(run_dir), *bad])
    # the reference is the rule planner on the same seeds and env: summarize_runs' reference row, to the digit
    from agents.ppo import planner_reference

    assert script.main(["--runs", str(run_dir), "--episodes", "1", "--guards", "none", "--reference", "idm-mobil"]) == 0
    ref = planner_reference(cfg.replace(visibility="off", seed=0, eval_episodes=1), "idm-mobil")
    assert f"| idm-mobil (vis=off, {cfg.perception}) | - | none | 1 | {ref['collision_rate']:.2f} | " \
        f"{ref['arrival_rate']:.2f} | {ref['mean_speed']:.1f} |" \
        in capsys.readouterr().out


def test_copy_finished_publishes_each_run_as_of_its_model(run_dir, tmp_path):
    """A grid training in another tree: a run mid-session (config.json and curve.csv ahead of model.zip) is
    copied as it stood at its last finished session, a consistent run that --resume continues; the CLI prints one
    line per run."""
    import shutil
    import sys

    from agents.ppo import copy_finished
    from agents.ppo.publish import PUBLISHED_FILES

    src, dst = tmp_path / "train", tmp_path / "main"
    shutil.copytree(run_dir, src / "a")
    cfg = PPOConfig(**SMALL, steps=256, n_envs=1)
    with pytest.raises(TrainingInterrupted):
        PPORun.train(cfg, src / "a", resume=True, progress=False, callbacks=[_CtrlC(200)])
    ahead = json.loads((src / "a" / "config.json").read_text())
    assert ahead["trained_steps"] > 128 and read_curve(src / "a" / "curve.csv")[-1]["step"] == 192
    (src / "b").mkdir()  # a run whose first session is still running: no model yet
    shutil.copy(run_dir / "config.json", src / "b" / "config.json")

    assert copy_finished(src, dst) == [
        {"run": "a", "step": 128, "before": None, "action": "copied"},
        {"run": "b", "step": None, "before": None, "action": "skipped: no model.zip yet"}]
    # best.zip goes along only where it is the published curve's best (tests/test_ppo_best.py)
    assert {p.name for p in (dst / "a").iterdir()} - {"best.zip"} == set(PUBLISHED_FILES) - {"best.zip"}
    assert not (dst / "b").exists()
    raw = json.loads((dst / "a" / "config.json").read_text())
    assert raw["trained_steps"] == 128 and [(s["from_step"], s["to_step"]) for s in raw["sessions"]] == [(0, 128)]
    assert raw["compute_s"] == ahead["sessions"][0]["wall_s"]
    assert [r["step"] for r in read_curve(dst / "a" / "curve.csv")] == [0, 64, 128]
    assert resume_point(dst / "a") == (dst / "a" / "model.zip", 128) and PPORun.load(dst / "a").trained_steps == 128
    assert not list(tmp_path.rglob(".*tmp*")) and not list(tmp_path.rglob(".*old*"))
    assert copy_finished(src, dst)[0]["action"] == "unchanged"

    final = PPORun.train(cfg, src / "a", resume=True, progress=False).trained_steps  # finished: its model is copied
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, str(repo / "scripts/train_ppo.py"), "--copy-finished", str(src), "--root",
                        str(dst)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert f"copied  a  at {final} (from 128)" in out and "skipped: no model.zip yet  b  at - (new)" in out
    assert read_curve(dst / "a" / "curve.csv") == read_curve(src / "a" / "curve.csv")
    assert json.loads((dst / "a" / "config.json").read_text())["sessions"] == \
        json.loads((src / "a" / "config.json").read_text())["sessions"]
    old = tmp_path / "old"
    shutil.copytree(run_dir, old / "a")
    assert copy_finished(old, dst)[0]["action"] == "kept: destination ahead"

    rows = read_curve(src / "a" / "curve.csv")
    from agents.ppo.curve import write_curve

    write_curve(src / "a" / "curve.csv", rows[:-1])  # the model's own evaluation is missing
    with pytest.raises(ValueError, match=rf"a/curve.csv: no evaluation at model.zip's step {final} \(last row "
                                         rf"{rows[-2]['step']}\)"):
        copy_finished(src, dst)
    with pytest.raises(ValueError, match="same folder"):
        copy_finished(dst, dst)
