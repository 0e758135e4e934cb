import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import imle_gym  # noqa: F401
from imle_agents import IMLEAgent
from imle_agents.common.normalizer import MinMaxNormalizer
from tests.conftest import toy_modes

TINY = {"down_dims": (16, 32), "n_groups": 4, "batch_size": 16, "n_samples": 4,
        "warmup_steps": 2}


@pytest.fixture(scope="module")
def pusht_agent(pusht_demos):
    env = gym.make("imle/PushT-v0")
    agent = IMLEAgent("MlpPolicy", env, seed=0, **TINY)
    return agent.learn(pusht_demos.subset(10, seed=0), n_steps=20)


@pytest.mark.slow
@pytest.mark.parametrize("reuse, steps", [(1, 600), (4, 1200)])
def test_learns_every_mode_from_20_samples_including_a_20_percent_one(reuse, steps):
    """Also with each selected latent reused for 4 visits (here 4 steps: the batch is
    the whole data), given the steps that reuse makes cheap: no mode is lost."""
    agent = IMLEAgent(
        "MlpPolicy", observation_space=spaces.Box(-1, 1, (1,), np.float32),
        action_space=spaces.Box(-3, 3, (1,), np.float32), seed=0, backbone="mlp",
        obs_horizon=1, pred_horizon=1, action_horizon=1, mlp_hidden=(64, 64), batch_size=20,
        learning_rate=1e-3, warmup_steps=20, valid_fraction=0.0, ema_decay=0.9,
        candidate_reuse=reuse,
    ).learn(toy_modes(), n_steps=steps)
    if reuse > 1:  # the cache was used: windows hold latents with visits left
        assert agent._latent_cache is not None and len(agent._latent_cache) == 20
    for x in (-0.8, 0.0, 0.5):
        samples = agent.sample(np.array([x], np.float32), n=400, seed=1)[:, 0, 0]
        major = np.abs(samples - (1 + 0.3 * x)) < 0.25
        minor = np.abs(samples - (-1 + 0.3 * x)) < 0.25
        assert major.mean() > 0.5, (x, major.mean())
        assert minor.sum() >= 4, (x, minor.mean())  # the 20% mode is not averaged away
        assert np.abs(samples - (-1 + 0.3 * x)).min() < 0.1


def test_policy_alias_must_match_the_space():
    env = gym.make("imle/PushT-v0", obs_type="pixels")
    with pytest.raises(ValueError, match="CnnPolicy"):
        IMLEAgent("MlpPolicy", env, **TINY)
    with pytest.raises(ValueError, match="unknown policy"):
        IMLEAgent("TransformerPolicy", env, **TINY)
    with pytest.raises(TypeError, match="unknown config key"):
        IMLEAgent("CnnPolicy", env, n_sample=3)
    with pytest.raises(ValueError, match="pred_horizon"):
        IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), pred_horizon=6, action_horizon=8)


def test_an_env_id_stands_for_its_env_as_in_sb3():
    by_id = IMLEAgent("MlpPolicy", "imle/PushT-v0", **TINY)
    env = gym.make("imle/PushT-v0")
    assert by_id.env_id == "imle/PushT-v0"
    assert by_id.observation_space == env.observation_space
    with pytest.raises(gym.error.UnregisteredEnv, match="imle_gym provides"):
        IMLEAgent("MlpPolicy", "imle/PushT-v9", **TINY)


def test_normaliser_maps_constant_dims_to_zero():
    data = np.array([[0.0, 5.0, 2.0], [10.0, 5.0, 4.0]])
    norm = MinMaxNormalizer.fit(data)
    y = norm.normalize(torch.tensor(data, dtype=torch.float32))
    torch.testing.assert_close(y, torch.tensor([[-1.0, 0.0, -1.0], [1.0, 0.0, 1.0]]))
    torch.testing.assert_close(norm.unnormalize(y), torch.tensor(data, dtype=torch.float32))


def test_predict_follows_sb3_batching(pusht_agent):
    env = gym.make("imle/PushT-v0")
    obs, _ = env.reset(seed=0)
    action, state = pusht_agent.predict(obs)
    assert action.shape == (2,) and env.action_space.contains(action)
    batch, _ = pusht_agent.predict(np.stack([obs] * 3))
    assert batch.shape == (3, 2)
    with pytest.raises(ValueError, match=r"expected \(5,\)"):
        pusht_agent.predict(obs[:4])
    bad = obs.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pusht_agent.predict(bad)


def test_deterministic_predictions_repeat_and_contexts_are_independent(pusht_agent):
    env = gym.make("imle/PushT-v0")
    obs, _ = env.reset(seed=0)
    obs2 = np.stack([obs, obs])

    def actions(state=None, steps=10):
        out = []
        for _ in range(steps):
            a, state = pusht_agent.predict(obs2, state=state, deterministic=True,
                                           episode_start=None if out else np.ones(2, bool))
            out.append(a)
        return np.array(out), state

    first, state = actions()
    second, _ = actions()
    np.testing.assert_array_equal(first, second)
    assert not np.allclose(first[:, 0], first[:, 1])  # per-env generators differ
    assert len(state) == 2 and len(state.envs[0].queue) == 6  # two plans of 8, 10 executed


def test_save_load_gives_identical_predictions(pusht_agent, tmp_path):
    env = gym.make("imle/PushT-v0")
    path = pusht_agent.save(tmp_path / "agent.zip")
    loaded = IMLEAgent.load(path, env=env, device="cpu")
    obs = np.stack([env.reset(seed=s)[0] for s in range(4)])
    a, _ = pusht_agent.predict(obs, deterministic=True, state=None, episode_start=np.ones(4))
    b, _ = loaded.predict(obs, deterministic=True, state=None, episode_start=np.ones(4))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pusht_agent.sample(obs[0], n=5, seed=3),
                                  loaded.sample(obs[0], n=5, seed=3))
    assert loaded.num_steps == pusht_agent.num_steps and loaded.config == pusht_agent.config


def test_a_save_cut_short_keeps_the_last_checkpoint_whole(pusht_agent, tmp_path, monkeypatch):
    """Ctrl-C while a save writes (the weights) leaves the earlier agent.zip loadable
    as it was and no temporary file beside it."""
    from imle_agents.common import checkpoint

    path = pusht_agent.save(tmp_path / "agent.zip")
    before = path.read_bytes()

    def ctrl_c(tensors):
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint, "st_save", ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        pusht_agent.save(path)
    assert path.read_bytes() == before and IMLEAgent.load(path).num_steps == pusht_agent.num_steps
    assert sorted(p.name for p in tmp_path.iterdir()) == ["agent.zip"]


def test_checkpoint_errors_are_clear(pusht_agent, tmp_path):
    import json
    import zipfile

    path = pusht_agent.save(tmp_path / "agent.zip")
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a checkpoint zip"):
        IMLEAgent.load(tmp_path / "junk.zip")
    with zipfile.ZipFile(path) as zf:
        files = {n: zf.read(n) for n in zf.namelist()}
    meta = json.loads(files["meta.json"])
    for change, message in ((("format_version", 99), "upgrade"),
                            (("agent_class", "DiffusionAgent"), "DiffusionAgent.load")):
        bad = dict(meta)
        bad[change[0]] = change[1]
        target = tmp_path / f"{change[0]}.zip"
        with zipfile.ZipFile(target, "w") as zf:
            for name, data in files.items():
                zf.writestr(name, json.dumps(bad) if name == "meta.json" else data)
        with pytest.raises(ValueError, match=message):
            IMLEAgent.load(target)
    with pytest.raises(ValueError, match="spaces"):
        IMLEAgent.load(path, env=gym.make("imle/PushT-v0", obs_type="keypoints"))


def test_resume_continues_steps_and_optimiser(pusht_agent, pusht_demos, tmp_path):
    path = pusht_agent.save(tmp_path / "agent.zip")
    resumed = IMLEAgent.load(path)
    assert resumed.optimizer.state_dict()["state"]  # Adam moments came back
    resumed.learn(pusht_demos.subset(10, seed=0), n_steps=3)
    assert resumed.num_steps == pusht_agent.num_steps + 3


def test_demos_must_match_the_agent(pusht_demos):
    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0", obs_type="keypoints"), **TINY)
    with pytest.raises(ValueError, match="obs_key"):
        agent.learn(pusht_demos.subset(2), n_steps=1)


def test_callback_returning_false_stops_training(pusht_demos):
    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), **TINY)
    agent.learn(pusht_demos.subset(4), n_steps=50, callback=lambda a: a.num_steps < 5)
    assert agent.num_steps == 5


def test_runs_under_sb3_evaluate_policy(pusht_agent):
    from stable_baselines3.common.evaluation import evaluate_policy

    env = gym.make("imle/PushT-v0", max_episode_steps=20)
    mean, _ = evaluate_policy(pusht_agent, env, n_eval_episodes=2, warn=False)
    assert np.isfinite(mean)


def test_image_and_dict_policies_train_and_act(pusht_demos):
    ds = pusht_demos.subset(1, seed=0)  # one episode is enough
    pixels = ds.render_obs("pixels_agent_pos")
    env = gym.make("imle/PushT-v0", obs_type="pixels_agent_pos")
    agent = IMLEAgent("MultiInputPolicy", env, **{**TINY, "batch_size": 2})
    agent.learn(pixels, n_steps=1)
    obs, _ = env.reset(seed=0)
    assert agent.predict(obs)[0].shape == (2,)
    env = gym.make("imle/PushT-v0", obs_type="pixels")
    agent = IMLEAgent("CnnPolicy", env, **{**TINY, "batch_size": 2})
    agent.learn(pixels, n_steps=1)
    assert agent.predict(env.reset(seed=0)[0])[0].shape == (2,)


def test_the_half_width_bf16_image_encoder_trains_and_predicts_in_float32(pusht_demos):
    pixels = pusht_demos.subset(1, seed=0).render_obs("pixels")
    env = gym.make("imle/PushT-v0", obs_type="pixels")
    paper = IMLEAgent("CnnPolicy", env, **{**TINY, "batch_size": 2})
    small = IMLEAgent("CnnPolicy", env, seed=0, **{**TINY, "batch_size": 2, "image_width": 32,
                                                    "image_bf16": True})
    enc = lambda a: sum(p.numel() for p in a.policy.encoder.parameters())  # noqa: E731
    assert enc(small) < 0.3 * enc(paper)
    small.learn(pixels, n_steps=2)
    assert np.isfinite(small.logs[-1]["loss"])
    window = {"obs": torch.as_tensor(pixels[0].obs["pixels"][:2][None])}
    cond = small.ema.averaged.condition(window)  # inference: float32, centre crop
    assert cond.dtype == torch.float32
    torch.testing.assert_close(cond, small.ema.averaged.condition(window), rtol=0, atol=0)


def test_async_envs_give_the_same_per_seed_results_and_frames(pusht_agent):
    from imle_agents.evaluation import evaluate

    kwargs = {"max_episode_steps": 24}
    runs = [evaluate(pusht_agent, "imle/PushT-v0", n_episodes=3, n_envs=2, env_kwargs=kwargs,
                     deterministic=True, record_episodes=1, progress_bar=False,
                     async_envs=mode) for mode in (False, True)]
    sync, parallel = runs
    np.testing.assert_array_equal(parallel.scores, sync.scores)
    np.testing.assert_array_equal(parallel.lengths, sync.lengths)
    assert len(parallel.frames) == len(sync.frames) == 1
    np.testing.assert_array_equal(np.stack(parallel.frames[0]), np.stack(sync.frames[0]))


def test_a_worker_gone_at_close_keeps_the_evaluation(pusht_agent, monkeypatch):
    """Every episode is scored before the workers close; a pipe reset then (seen on CI
    with Kitchen) terminates the workers instead of failing the evaluation."""
    import gymnasium as gym

    from imle_agents.evaluation import evaluate

    real_close, closed = gym.vector.AsyncVectorEnv.close, []

    def reset_at_close(self, **kwargs):
        real_close(self, terminate=True)
        closed.append(self)
        raise ConnectionResetError(104, "Connection reset by peer")

    monkeypatch.setattr(gym.vector.AsyncVectorEnv, "close", reset_at_close)
    result = evaluate(pusht_agent, "imle/PushT-v0", n_episodes=2, n_envs=2,
                      env_kwargs={"max_episode_steps": 8}, progress_bar=False,
                      async_envs=True)
    assert len(result.scores) == 2 and len(closed) == 1
    assert not any(process.is_alive() for process in closed[0].processes)


def test_consistency_picks_the_candidate_that_continues_the_plan(pusht_agent, tmp_path):
    from imle_agents.common.context import PolicyContext

    agent = IMLEAgent.load(pusht_agent.save(tmp_path / "agent.zip"), consistency=True,
                           n_candidates=5, reset_period=10)
    policy = agent.ema.averaged
    unnorm = policy.action_normalizer.unnormalize
    ctx = PolicyContext(1, 2, 0, True, torch.Generator())
    env = ctx.envs[0]
    env.n_replans = 3
    env.previous_chunk = unnorm(torch.full((16, 2), 0.5))  # env units, as predict keeps it
    levels = (-1.0, 0.0, 0.45, 0.9, 1.0)  # normalised; the third continues the plan
    candidates = unnorm(torch.stack([torch.full((16, 2), v) for v in levels]))[None]
    policy.candidates = lambda obs, z: candidates
    obs = {"obs": torch.zeros(1, 2, 5)}
    torch.testing.assert_close(agent._plan(obs, [env])[0], candidates[0, 2])
    env.n_replans = 10  # a reset re-plan chooses at random (the first i.i.d. candidate)
    torch.testing.assert_close(agent._plan(obs, [env])[0], candidates[0, 0])
    # The authors' reset: the candidate nearest a fresh N(0, I) draw (normalised units).
    agent.config.reset_choice = "nearest_gaussian"
    state = env.generator.get_state()
    torch.randn((5, 16, 2), generator=env.generator)  # the latents _plan draws first
    draw = torch.randn((16, 2), generator=env.generator)
    env.generator.set_state(state)
    nearest = int(torch.stack([torch.full((16, 2), v) - draw for v in levels])
                  .flatten(1).norm(dim=1).argmin())
    assert nearest == 1  # the level-0 chunk: a Gaussian draw lies nearest its mean
    torch.testing.assert_close(agent._plan(obs, [env])[0], candidates[0, nearest])


def test_periodic_evaluation_keeps_the_best_weights(pusht_demos, tmp_path):
    from imle_agents.common.callbacks import EvalCallback

    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), **TINY)
    best = EvalCallback("imle/PushT-v0", eval_freq=2, n_episodes=1,
                        best_model_save_path=str(tmp_path / "best.zip"))
    agent.learn(pusht_demos.subset(2), n_steps=4, callback=best)
    assert [h[0] for h in best.history] == [2, 4]
    assert best.best_score == max(h[1] for h in best.history)
    assert (tmp_path / "best.zip").exists() and best.best_state is not None
    best.restore_best()


def test_validation_leaves_the_training_randomness_alone(pusht_agent, pusht_demos):
    from imle_gym.demos import SequenceDataset

    windows = SequenceDataset(pusht_demos.subset(2, seed=1), ["state"], 2, 16)
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    first = pusht_agent.validation_loss(windows)
    assert torch.equal(torch.rand(3), expected)
    assert pusht_agent.validation_loss(windows) == first  # fixed draws: it repeats


def test_a_time_budget_is_spent_whole_and_the_schedule_ends_at_the_last_step():
    from imle_agents.common.budget import StepBudgetClock

    # Steps take 1 s for the first 20 (warm-up), then 0.5 s: a 60 s budget fits 20 + 80.
    clock, now, step = StepBudgetClock(1.0), 0.0, 0
    clock.start(now)
    while step < clock.planned:
        now += 1.0 if step < 20 else 0.5
        step += 1
        clock.update(step, now)
    assert step == clock.planned and 98 <= step <= 100 and now <= 60.0 + 0.5
    capped = StepBudgetClock(1.0, step_cap=30)  # a step budget that ends first still wins
    capped.start(0.0)
    assert capped.update(20, 20.0) == 30


def test_learn_for_minutes_ends_the_lr_schedule_at_its_last_step(pusht_demos, monkeypatch):
    import itertools

    import imle_agents.common.trainer as trainer

    ticks = itertools.count(0.0, 0.05)  # a clock that advances 50 ms per reading
    monkeypatch.setattr(trainer.time, "perf_counter", lambda: next(ticks))
    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), seed=0, **TINY)
    agent.learn(pusht_demos.subset(4, seed=0), max_minutes=0.1)  # 6 s of that clock
    assert 40 <= agent.num_steps <= 120 and agent.total_steps == agent.num_steps
    assert agent.scheduler.get_last_lr()[0] < 0.05 * agent.config.learning_rate


def test_one_rollout_rule_plans_only_the_envs_whose_queue_is_empty():
    from collections import deque

    from imle_agents.common.context import executed_part, next_actions

    chunks = np.arange(2 * 16 * 1, dtype=float).reshape(2, 16, 1)  # T_p = 16, A = 1
    part = executed_part(chunks, obs_horizon=2, action_horizon=8, low=-1e9, high=20)
    assert part.shape == (2, 8, 1) and part[0, 0, 0] == 1 and part[1, -1, 0] == 20  # clipped
    calls = []

    def plan(need):
        calls.append(list(need))
        return [np.full((3, 1), float(i)) for i in need]

    queues = [deque([np.array([9.0])]), deque(), deque()]
    assert next_actions(queues, plan).ravel().tolist() == [9.0, 1.0, 2.0]
    assert next_actions(queues, plan).ravel().tolist() == [0.0, 1.0, 2.0]
    assert calls == [[1, 2], [0]] and [len(q) for q in queues] == [2, 1, 1]


def test_the_trainer_owns_its_state_and_sees_only_what_the_agent_hands_it(pusht_demos):
    """common/trainer.py reads no attribute of an agent (it gets a TrainingSpec); the agent
    reads its logs, steps and evaluation through the trainer, and reseeding reaches the
    trainer's batch order."""
    import ast
    from pathlib import Path

    import imle_agents.common.trainer as trainer_module

    tree = ast.parse(Path(trainer_module.__file__).read_text())
    touched = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)
               and isinstance(n.value, ast.Name) and n.value.id == "agent"}
    assert not touched, f"the trainer reads agent.{touched}"
    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), seed=0, **TINY)
    agent.learn(pusht_demos.subset(4, seed=0), n_steps=3, log_interval=1)
    assert agent.logs is agent.trainer.logs and len(agent.logs) == 3
    assert agent.num_steps == agent.trainer.num_steps == 3 and agent.demo_keys == {"obs": "state"}
    agent.set_random_seed(7)
    assert agent.trainer.spec.seed == 7
    np.testing.assert_array_equal(agent.trainer.rng.permutation(10),
                                  np.random.default_rng(7).permutation(10))
