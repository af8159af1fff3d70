"""Known-answer tests of the algorithm in ppo_continuous.train(), from the equations of the GAE paper
(Schulman et al. 2016) and the PPO paper (Schulman et al. 2017), as CleanRL's ppo_continuous_action.py
implements them; the expected numbers are written out here or computed here from those equations, never
recorded from this trainer.

- GAE (GAE paper, eq. 11-16): delta_t = r_t + gamma V(s_{t+1}) - V(s_t), A_t = sum_l (gamma lambda)^l
  delta_{t+l}, both cut where an episode ends (CleanRL: at a termination and at a truncation alike, no
  bootstrap), the last step bootstrapped from V(s_T) unless it ended an episode; returns R_t = A_t + V(s_t).
- PPO (PPO paper, eq. 7 and 9): the loss -min(r A, clip(r, 1 - eps, 1 + eps) A) = max(-r A, -clip(r) A),
  r = exp(logp_new - logp_old), A normalised per minibatch (its mean and Bessel-corrected std, + 1e-8); the
  clipped value loss 0.5 max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2) (CleanRL's
  --clip-vloss); lr = (1 - (iteration - 1) / num_iterations) lr0; each epoch a fresh permutation of the
  batch (the seed's RandomState shuffle, in place), cut into disjoint minibatches that cover it.
- One whole update against a plain reference written below from those equations (CleanRL's batch layout,
  a Python loop over epochs and minibatches, torch.optim.Adam with eps 1e-5, nn.utils.clip_grad_norm_, a
  plain 64-64 tanh actor and critic): every parameter within 1e-5, for every head, for a lone seed and for
  a seed inside a pack.

train() runs as it is. The tests replace only its inputs, through names it looks up at call time (a
scripted vector env for make_envs, a critic and log-probabilities read from the scripted observations), or
watch what it passes between its functions (update_rows, FlatAdam.step, the batched pass).
"""

import contextlib
import csv
import io
import os

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

import ppo_continuous as pc
import toy_envs
from policies import HEADS, GaussianHead, make_head

# the trainer's packed parameters are strided views (ppo_continuous filters this warning too)
pytestmark = pytest.mark.filterwarnings("ignore:grad and param do not obey the gradient layout contract")


def train_quietly(tmp_path, **kw):
    with contextlib.redirect_stdout(io.StringIO()):
        summary = pc.train(pc.Args(logdir=str(tmp_path), **kw))
    return summary if isinstance(summary, list) else [summary]


def update_rows_of(tmp_path, summary) -> list[dict]:
    with open(os.path.join(tmp_path, summary["run_dir"], "updates.csv")) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


# ------------------------------------------------------------------------------------------------------
# A scripted rollout: the trainer's inputs written out
# ------------------------------------------------------------------------------------------------------
# The scripted observation's columns: the value the critic gives the state in the batched pass after the
# rollout (V_old), the value it gives it in the update (V_new), the log-ratio logp_new - logp_old of the
# action taken in it, and the state's row in CleanRL's flat batch (t * num_envs + env).
V_OLD, V_NEW, RHO, ROW = range(4)


class ScriptedEnvs:
    """make_envs's interface over a script: obs (T + 1, N, 4), obs[0] from reset and obs[t + 1] from step t;
    rewards, terminations, truncations (T, N). Rollouts longer than T repeat the script's steps."""

    def __init__(self, obs, rewards, terminations, truncations):
        dtypes = (np.float32, np.float32, bool, bool)
        self.script = [np.asarray(x, t) for x, t in zip((obs, rewards, terminations, truncations), dtypes)]
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (obs.shape[2],), np.float32)
        self.single_action_space = gym.spaces.Box(np.float32(-1), np.float32(1), (1,), np.float32)
        self.t = 0

    def reset(self, seed):
        return self.script[0][0].copy()

    def step(self, actions):
        obs, rewards, terminations, truncations = self.script
        t, self.t = self.t % len(rewards), self.t + 1
        return obs[t + 1].copy(), rewards[t].copy(), terminations[t].copy(), truncations[t].copy(), []

    def take_step_seconds(self):
        return 0.0

    def stop(self, ids):
        pass

    def obs_rms(self, i):
        return gym.wrappers.utils.RunningMeanStd(shape=self.single_observation_space.shape)

    def close(self):
        pass


class ScriptedHead(GaussianHead):
    """A Gaussian head whose log-probability is the actor's (scripted) output in the update and 0 in the
    batched pass after the rollout: the update's log-ratio is then the observation's RHO column."""

    def log_prob(self, out, sample):
        return out.sum(-1) if torch.is_grad_enabled() else torch.zeros(out.shape[:-1])


def scripted_run(monkeypatch, tmp_path, script, **kw):
    """train() on a script (ScriptedEnvs' arrays), the critic's values and the log-ratios read from the
    observations (the real networks' outputs times 0 keep the loss's graph: their gradients are 0, so the
    scripted numbers hold in every minibatch). Returns ([each seed's updates.csv rows], record): the returns
    and values update_rows got, the ROW ids of every minibatch the actor saw (S, minibatch) and the learning
    rate of every optimizer step."""
    record = {"returns": [], "values": [], "minibatch_rows": [], "lr": []}

    class ScriptedMLP(pc.PackedMLP):
        def __init__(self, stacked, prefix):
            super().__init__(stacked, prefix)
            self.prefix = prefix

        def __call__(self, x):
            real = super().__call__(x)
            if self.prefix == "actor":
                if torch.is_grad_enabled():
                    record["minibatch_rows"].append(x[..., ROW].detach().numpy().astype(int))
                column = RHO
            else:
                column = V_NEW if torch.is_grad_enabled() else V_OLD
            return x[..., column : column + 1] + 0 * real

    def update_rows(diagnostics, ratios, ratio_active, clip_coef, returns, values):
        record["returns"].append(returns.copy())
        record["values"].append(values.copy())
        return original_update_rows(diagnostics, ratios, ratio_active, clip_coef, returns, values)

    def step(self, rows=None):
        record["lr"].append(self.lr)
        return original_step(self, rows)

    original_update_rows, original_step = pc.update_rows, pc.FlatAdam.step
    monkeypatch.setattr(pc, "make_envs", lambda *a, **k: ScriptedEnvs(*script))
    monkeypatch.setattr(pc, "make_head", lambda name, act_dim, **k: ScriptedHead(act_dim, k["sigma_init"]))
    monkeypatch.setattr(pc, "PackedMLP", ScriptedMLP)
    monkeypatch.setattr(pc, "update_rows", update_rows)
    monkeypatch.setattr(pc.FlatAdam, "step", step)
    summaries = train_quietly(tmp_path, env="ToyTarget-v0", policy="gaussian", **kw)
    assert all(s["status"] == "complete" for s in summaries)
    return [update_rows_of(tmp_path, s) for s in summaries], record


# The hand-computed case: T = 4 steps of 2 envs, gamma 0.9, lambda 0.5 (gamma lambda = 0.45), arrays
# (t, env). Env 0's episode terminates at its step 1 and the rollout bootstraps from V(s_4) = 3; env 1's is
# truncated at its step 2, and again at the rollout's last step, so its V(s_4) = 10 must not be used.
GAMMA, LAMBDA = 0.9, 0.5
REWARDS = [[1.0, -1.0], [2.0, 0.5], [3.0, 1.0], [4.0, 2.0]]
TERMINATED = [[0, 0], [1, 0], [0, 0], [0, 0]]
TRUNCATED = [[0, 0], [0, 0], [0, 1], [0, 1]]
VALUES = [[0.5, 1.0], [1.0, 0.0], [2.0, 2.0], [1.5, 0.5], [3.0, 10.0]]  # V(s_t), t = 0 .. 4
# env 0: delta = (1 + .9 * 1 - .5, 2 - 1 (terminated), 3 + .9 * 1.5 - 2, 4 + .9 * 3 - 1.5)
#              = (1.4, 1, 2.35, 5.2)
#        A_3 = 5.2, A_2 = 2.35 + .45 * 5.2 = 4.69, A_1 = 1 (cut), A_0 = 1.4 + .45 * 1 = 1.85
# env 1: delta = (-1 + .9 * 0 - 1, .5 + .9 * 2 - 0, 1 - 2 (truncated), 2 - .5 (truncated))
#              = (-2, 2.3, -1, 1.5)
#        A_3 = 1.5, A_2 = -1 (cut), A_1 = 2.3 + .45 * -1 = 1.85, A_0 = -2 + .45 * 1.85 = -1.1675
ADVANTAGES = [[1.85, -1.1675], [1.0, 1.85], [4.69, -1.0], [5.2, 1.5]]
RETURNS = [[2.35, -0.1675], [2.0, 1.85], [6.69, 1.0], [6.7, 2.0]]  # A_t + V(s_t)
# For the losses: the update's value of each state, and the log-ratio of its action (ratios e^0.5 = 1.65,
# e^-0.5 = 0.61, e^0.4 = 1.49, e^-0.4 = 0.67 lie outside [0.8, 1.2], e^0.1 and e^0 inside).
NEW_VALUES = [[1.5, 1.1], [0.0, -0.5], [3.0, 1.0], [1.5, 2.5]]
LOG_RATIOS = [[0.5, 0.5], [-0.5, -0.5], [0.4, -0.4], [0.1, 0.0]]


def hand_script(seeds=1):
    """ScriptedEnvs' arrays for `seeds` packed seeds of 2 envs each: seed k's is the hand-computed case
    times k + 1 (rewards and values, so its advantages and returns are k + 1 times the hand's; GAE is
    linear in them), its envs in the opposite order for odd k, so a mask or value of the wrong seed or env
    would show."""
    T, E = len(REWARDS), 2
    obs, rewards, terms, truncs = [], [], [], []
    for k in range(seeds):
        order = [0, 1] if k % 2 == 0 else [1, 0]
        scale = k + 1.0
        block = np.zeros((T + 1, E, 4))
        block[:, :, V_OLD] = scale * np.array(VALUES)[:, order]
        block[:T, :, V_NEW] = scale * np.array(NEW_VALUES)[:, order]
        block[:T, :, RHO] = np.array(LOG_RATIOS)[:, order]
        block[:, :, ROW] = np.arange(T + 1)[:, None] * E + np.arange(E)
        obs.append(block)
        rewards.append(scale * np.array(REWARDS)[:, order])
        terms.append(np.array(TERMINATED)[:, order])
        truncs.append(np.array(TRUNCATED)[:, order])
    return tuple(np.concatenate(x, 1) for x in (obs, rewards, terms, truncs))


# one iteration of the case, one minibatch, one epoch
HAND = {"num_steps": 4, "num_envs": 2, "total_timesteps": 8, "gamma": GAMMA, "gae_lambda": LAMBDA,
        "num_minibatches": 1, "update_epochs": 1}  # fmt: skip


# ------------------------------------------------------------------------------------------------------
# GAE
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seeds", [1, 2])
def test_gae_of_a_termination_a_truncation_and_a_bootstrap_is_the_hand_computed_one(
    tmp_path, monkeypatch, seeds
):
    _, record = scripted_run(monkeypatch, tmp_path, hand_script(seeds), seed=1, num_seeds=seeds,
                             exp_name="gae{seed}", **HAND)  # fmt: skip
    (returns,), (values,) = record["returns"], record["values"]  # (S, T, E), one update
    for k in range(seeds):
        order = [0, 1] if k % 2 == 0 else [1, 0]
        expected_a, expected_r = ((k + 1) * np.array(x)[:, order] for x in (ADVANTAGES, RETURNS))
        np.testing.assert_allclose(values[k], (k + 1) * np.array(VALUES)[:4, order], rtol=0, atol=0)
        np.testing.assert_allclose(returns[k], expected_r, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(returns[k] - values[k], expected_a, rtol=1e-6, atol=1e-6)


# ------------------------------------------------------------------------------------------------------
# The losses: clipped surrogate, clipped value loss, per-minibatch advantage normalisation
# ------------------------------------------------------------------------------------------------------
def ppo_losses(rows, clip_coef, norm_adv, clip_vloss, ratio_clip=True, adv=None):
    """The PPO paper's losses of the minibatch `rows` (indices into the flat hand-computed batch), in float64
    from the script's float32 inputs: (policy loss, value loss, old_approx_kl, approx_kl). ratio_clip=False
    and adv (the minibatch's advantages as given) are the wrong variants the case must tell apart."""
    ret, v_old, v_new, rho = (np.array(x, np.float32).reshape(-1)[rows].astype(np.float64)
                              for x in (RETURNS, VALUES[:4], NEW_VALUES, LOG_RATIOS))  # fmt: skip
    ratio = np.exp(rho)
    if adv is None:
        adv = np.array(ADVANTAGES, np.float32).reshape(-1)[rows].astype(np.float64)
        if norm_adv:  # the minibatch's mean and std (Bessel's correction, as torch.std)
            adv = (adv - adv.mean()) / (adv.std(ddof=1) + 1e-8)
    # L^CLIP = E[min(r A, clip(r, 1 - eps, 1 + eps) A)], minimised as its negative
    clipped_ratio = np.clip(ratio, 1 - clip_coef, 1 + clip_coef) if ratio_clip else ratio
    pg_loss = np.mean(np.maximum(-adv * ratio, -adv * clipped_ratio))
    unclipped = (v_new - ret) ** 2
    if clip_vloss:
        clipped = (v_old + np.clip(v_new - v_old, -clip_coef, clip_coef) - ret) ** 2
        v_loss = 0.5 * np.mean(np.maximum(unclipped, clipped))
    else:
        v_loss = 0.5 * np.mean(unclipped)
    return pg_loss, v_loss, np.mean(-rho), np.mean((ratio - 1) - rho)


def last_minibatch(seed, update_epochs, num_minibatches, batch_size=8):
    """The rows of the last epoch's last minibatch: the end of that epoch's permutation, the seed's
    RandomState shuffling arange(batch_size) in place once an epoch (CleanRL's np.random.seed, shuffle)."""
    shuffler, b_inds = np.random.RandomState(seed), np.arange(batch_size)
    for _ in range(update_epochs):
        shuffler.shuffle(b_inds)
    return b_inds[batch_size - batch_size // num_minibatches :]


def test_the_losses_of_the_whole_hand_case_by_hand():
    """ppo_losses itself, on the whole batch without normalisation, against sums written out."""
    e = np.exp
    # max(-A r, -A clip(r, .8, 1.2)) by row: A = 1.85, -1.1675, 1, 1.85, 4.69, -1, 5.2, 1.5
    pg_terms = [
        -1.85 * 1.2,
        1.1675 * e(0.5),
        -e(-0.5),
        -1.85 * e(-0.5),
        -4.69 * 1.2,
        0.8,
        -5.2 * e(0.1),
        -1.5,
    ]
    # (V_new - R)^2: .85^2, 1.2675^2, 2^2, 2.35^2, 3.69^2, 0, 5.2^2, .5^2
    unclipped = 0.7225 + 1.60655625 + 4 + 5.5225 + 13.6161 + 0 + 27.04 + 0.25  # 52.75765625
    # max with (V_old + clip(V_new - V_old, -.2, .2) - R)^2: rows 0, 4, 5, 7 take the clipped value
    # (.7 - 2.35)^2, (2.2 - 6.69)^2, (1.8 - 1)^2, (.7 - 2)^2
    clipped = 2.7225 + 1.60655625 + 4 + 5.5225 + 20.1601 + 0.64 + 27.04 + 1.69  # 63.38165625
    every = np.arange(8)
    pg, v, _, _ = ppo_losses(every, 0.2, False, True)
    assert pg == pytest.approx(np.mean(pg_terms), rel=1e-6)
    assert v == pytest.approx(0.5 * clipped / 8, rel=1e-6)
    assert ppo_losses(every, 0.2, False, False)[1] == pytest.approx(0.5 * unclipped / 8, rel=1e-6)


# (norm_adv, clip_vloss, clip_coef, num_minibatches, update_epochs) of the loss test, on seed 3
LOSS_CASES = [(True, True, 0.2, 1, 1), (False, False, 0.2, 1, 1), (False, True, 0.2, 1, 1),
              (True, False, 0.35, 1, 1), (True, True, 0.35, 2, 2), (True, True, 0.2, 4, 3)]  # fmt: skip


def case_id(case):
    norm_adv, clip_vloss, clip_coef, num_minibatches, update_epochs = case
    return (f"{'norm' if norm_adv else 'raw'}-{'vclip' if clip_vloss else 'noclip'}-{clip_coef}-"
            f"{num_minibatches}mb-{update_epochs}ep")  # fmt: skip


@pytest.mark.parametrize("case", LOSS_CASES, ids=case_id)
def test_the_hand_case_tells_the_loss_variants_apart(case):
    """Each loss test would fail on a loss without the ratio clip, without the value clip (where it is on),
    without the normalisation (where it is on), or normalised over the batch instead of the minibatch."""
    norm_adv, clip_vloss, clip_coef, num_minibatches, update_epochs = case
    rows = last_minibatch(3, update_epochs, num_minibatches)
    pg, v, _, _ = ppo_losses(rows, clip_coef, norm_adv, clip_vloss)
    if len(rows) > 2:  # a minibatch of 2 has normalised advantages +-1/sqrt(2): no ratio clip is active
        assert abs(pg - ppo_losses(rows, clip_coef, norm_adv, clip_vloss, ratio_clip=False)[0]) > 1e-2
    if clip_vloss:
        assert abs(v - ppo_losses(rows, clip_coef, norm_adv, False)[1]) > 1e-2
    if norm_adv:
        assert abs(pg - ppo_losses(rows, clip_coef, False, clip_vloss)[0]) > 1e-2
    if norm_adv and num_minibatches > 1:
        every = np.array(ADVANTAGES, np.float64).reshape(-1)
        batch_normalised = ((every - every.mean()) / (every.std(ddof=1) + 1e-8))[rows]
        assert abs(pg - ppo_losses(rows, clip_coef, True, clip_vloss, adv=batch_normalised)[0]) > 1e-2


@pytest.mark.parametrize("case", LOSS_CASES, ids=case_id)
def test_the_losses_are_ppos_clipped_surrogate_and_clipped_value_loss(tmp_path, monkeypatch, case):
    norm_adv, clip_vloss, clip_coef, num_minibatches, update_epochs = case
    seed = 3
    settings = {"norm_adv": norm_adv, "clip_vloss": clip_vloss, "clip_coef": clip_coef,
                "num_minibatches": num_minibatches, "update_epochs": update_epochs}  # fmt: skip
    (rows,), record = scripted_run(monkeypatch, tmp_path, hand_script(), seed=seed, **{**HAND, **settings})
    # The logged losses are those of the last epoch's last minibatch (CleanRL's)
    last = last_minibatch(seed, update_epochs, num_minibatches)
    np.testing.assert_array_equal(record["minibatch_rows"][-1][0], last)
    pg_loss, v_loss, old_approx_kl, approx_kl = ppo_losses(last, clip_coef, norm_adv, clip_vloss)
    (row,) = rows
    assert row["losses/policy_loss"] == pytest.approx(pg_loss, rel=1e-5, abs=1e-6)
    assert row["losses/value_loss"] == pytest.approx(v_loss, rel=1e-5, abs=1e-6)
    assert row["losses/old_approx_kl"] == pytest.approx(old_approx_kl, rel=1e-5, abs=1e-6)
    assert row["losses/approx_kl"] == pytest.approx(approx_kl, rel=1e-5, abs=1e-6)
    # every minibatch's fraction of |r - 1| > eps, averaged: each epoch covers the batch once
    ratio = np.exp(np.array(LOG_RATIOS, np.float32).reshape(-1).astype(np.float64))
    assert row["losses/clipfrac"] == pytest.approx(np.mean(np.abs(ratio - 1) > clip_coef))


# ------------------------------------------------------------------------------------------------------
# The learning-rate schedule and the minibatch partition
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("anneal_lr", [True, False])
def test_the_learning_rate_is_annealed_linearly_once_an_iteration(tmp_path, monkeypatch, anneal_lr):
    lr0, iterations, steps = 1e-3, 4, 2 * 3  # 2 minibatches, 3 epochs: 6 optimizer steps an iteration
    # 4 iterations of 8 steps: the 5 steps over 32 make no fifth (num_iterations = total // batch)
    settings = {"learning_rate": lr0, "anneal_lr": anneal_lr, "num_minibatches": 2, "update_epochs": 3,
                "total_timesteps": 37}  # fmt: skip
    (rows,), record = scripted_run(monkeypatch, tmp_path, hand_script(), **{**HAND, **settings})
    # frac = 1 - (iteration - 1) / num_iterations, iteration = 1 .. num_iterations: 1, 3/4, 1/2, 1/4
    fracs = [1.0, 0.75, 0.5, 0.25] if anneal_lr else [1.0] * iterations
    assert record["lr"] == pytest.approx([f * lr0 for f in fracs for _ in range(steps)], rel=1e-12)
    assert [row["learning_rate"] for row in rows] == pytest.approx([f * lr0 for f in fracs], rel=1e-12)


@pytest.mark.parametrize("seeds", [1, 2])
def test_each_epoch_is_a_permutation_of_the_batch_cut_into_disjoint_minibatches(tmp_path, monkeypatch, seeds):
    T, E, M, epochs, first = 8, 2, 4, 3, 11
    obs = np.zeros((T + 1, seeds * E, 4))
    obs[:, :, ROW] = np.tile(np.arange(T + 1)[:, None] * E + np.arange(E), (1, seeds))
    zeros = np.zeros((T, seeds * E))
    _, record = scripted_run(monkeypatch, tmp_path, (obs, zeros, zeros, zeros), seed=first, num_seeds=seeds,
                             exp_name="p{seed}", num_steps=T, num_envs=E, total_timesteps=T * E,
                             num_minibatches=M, update_epochs=epochs)  # fmt: skip
    seen = np.stack(record["minibatch_rows"])  # (epochs * M, S, minibatch)
    assert seen.shape == (epochs * M, seeds, T * E // M)
    for k in range(seeds):
        shuffler = np.random.RandomState(first + k)  # CleanRL's np.random.seed(seed) stream
        b_inds = np.arange(T * E)
        for epoch in range(epochs):
            minibatches = seen[epoch * M : (epoch + 1) * M, k]
            # disjoint and covering: the epoch's minibatches together are the batch, each row once
            np.testing.assert_array_equal(np.sort(minibatches.reshape(-1)), np.arange(T * E))
            shuffler.shuffle(b_inds)  # in place: each epoch shuffles the last epoch's order
            np.testing.assert_array_equal(minibatches.reshape(-1), b_inds)
    if seeds == 2:  # each seed its own stream
        assert not np.array_equal(seen[:, 0], seen[:, 1])


# ------------------------------------------------------------------------------------------------------
# One whole update against a plain reference
# ------------------------------------------------------------------------------------------------------
class EndsEarlyTarget(toy_envs.ToyTargetEnv):
    """ToyTarget in two action dimensions, whose episode also terminates when the first action component
    passes 0.8 (a few times a rollout at sigma 0.5), beside the time limit's truncations (20 steps)."""

    def __init__(self):
        super().__init__(target=0.3, dim=2)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated or bool(action[0] > 0.8), truncated, info


if "KnownAnswerTarget-v0" not in gym.registry:
    gym.register("KnownAnswerTarget-v0", entry_point=EndsEarlyTarget, max_episode_steps=20)

# One iteration of 2 envs x 48 steps, 4 minibatches of 24, 2 epochs (CleanRL's defaults otherwise: lr 3e-4,
# clip 0.2, max_grad_norm 0.5, ...).
UPDATE = {"env": "KnownAnswerTarget-v0", "num_steps": 48, "num_envs": 2, "total_timesteps": 96,
          "num_minibatches": 4, "update_epochs": 2, "save_model": True}  # fmt: skip
# Added to the batched pass's old log-probabilities and values (by row, in turn), so that the update has
# ratios far outside [0.8, 1.2] (e^-0.4, e^0.4) and values that move further than the clip allows.
LOGPROB_OFFSETS, VALUE_OFFSETS = (0.0, 0.4, -0.4), (0.0, 0.5, 0.0, -0.5)
SQRT2 = np.sqrt(2)  # CleanRL's hidden-layer gain


def layer_init(layer, std=SQRT2, bias_const=0.0):
    """CleanRL's."""
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class PlainAgent(nn.Module):
    """CleanRL's Agent: critic and actor mean as nn.Sequential 64-64 tanh MLPs (the init of its seed), the
    head as the distribution (with its log_std, where it has one)."""

    def __init__(self, obs_dim, head):
        super().__init__()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )  # fmt: skip
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, head.n_outputs), std=0.01),
        )  # fmt: skip
        self.head = head

    def trainer_state(self) -> dict:
        """The parameters under the trainer's names (Agent: critic.l1 .. l3, actor.l1 .. l3, head.*)."""
        pairs = [("critic", "critic"), ("actor_mean", "actor")]
        names = {f"{mine}.{2 * i}": f"{theirs}.l{i + 1}" for mine, theirs in pairs for i in range(3)}
        state = {}
        for name, p in self.named_parameters():
            module, _, leaf = name.rpartition(".")
            state[f"{names.get(module, module)}.{leaf}"] = p.detach().clone()
        return state


def plain_agent(policy, seed, obs_dim, act_dim):
    torch.manual_seed(seed)  # CleanRL's seeding, then the head (no draws) and the networks, critic first
    head = make_head(policy, act_dim, sigma_init=0.5)
    return PlainAgent(obs_dim, head)


def reference_update(agent, batch, args: pc.Args, seed: int):
    """One PPO update as the papers and CleanRL write it, on one seed's batch (arrays (T, E, ...))."""
    obs, samples, logprobs, rewards, dones, values, next_value, next_done = (
        torch.as_tensor(batch[key]) for key in
        ("obs", "samples", "logprobs", "rewards", "dones", "values", "next_value", "next_done")
    )  # fmt: skip
    T = rewards.shape[0]
    # GAE: delta_t = r_t + gamma V(s_{t+1}) (1 - d_{t+1}) - V(s_t),
    #      A_t = delta_t + gamma lambda (1 - d_{t+1}) A_{t+1}, d_{t+1}: an episode ended at step t
    advantages = torch.zeros_like(rewards)
    lastgaelam = 0
    for t in reversed(range(T)):
        if t == T - 1:
            nextnonterminal, nextvalues = 1.0 - next_done, next_value
        else:
            nextnonterminal, nextvalues = 1.0 - dones[t + 1], values[t + 1]
        delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
        advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
    returns = advantages + values

    # CleanRL's batch: (steps, envs) flattened, row t * num_envs + env
    b_obs = obs.reshape(-1, obs.shape[-1])
    b_samples = samples.reshape(-1, samples.shape[-1])
    b_logprobs, b_advantages, b_returns, b_values = (
        x.reshape(-1) for x in (logprobs, advantages, returns, values)
    )
    batch_size = b_obs.shape[0]
    minibatch_size = batch_size // args.num_minibatches
    num_iterations, iteration = args.total_timesteps // batch_size, 1
    frac = 1.0 - (iteration - 1.0) / num_iterations if args.anneal_lr else 1.0
    optimizer = torch.optim.Adam(agent.parameters(), lr=frac * args.learning_rate, eps=1e-5)
    shuffler, b_inds = np.random.RandomState(seed), np.arange(batch_size)
    for _ in range(args.update_epochs):
        shuffler.shuffle(b_inds)
        for start in range(0, batch_size, minibatch_size):
            mb_inds = b_inds[start : start + minibatch_size]
            out = agent.actor_mean(b_obs[mb_inds])
            newlogprob = agent.head.log_prob(out, b_samples[mb_inds])
            entropy = agent.head.entropy(out)
            newvalue = agent.critic(b_obs[mb_inds]).view(-1)
            ratio = (newlogprob - b_logprobs[mb_inds]).exp()

            mb_advantages = b_advantages[mb_inds]
            if args.norm_adv:
                mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)
            pg_loss = torch.max(
                -mb_advantages * ratio,
                -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef),
            ).mean()

            mb_returns, mb_values = b_returns[mb_inds], b_values[mb_inds]
            if args.clip_vloss:
                v_clipped = mb_values + torch.clamp(newvalue - mb_values, -args.clip_coef, args.clip_coef)
                v_loss = 0.5 * torch.max((newvalue - mb_returns) ** 2, (v_clipped - mb_returns) ** 2).mean()
            else:
                v_loss = 0.5 * ((newvalue - mb_returns) ** 2).mean()

            loss = pg_loss - args.ent_coef * entropy.mean() + args.vf_coef * v_loss
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
            optimizer.step()


class RecordingEnvs:
    """The trainer's vector env, recording what it returns (copies) and the actions it gets."""

    def __init__(self, envs):
        self.envs, self.obs, self.actions, self.rewards, self.ended = envs, [], [], [], []

    def reset(self, seed):
        obs = self.envs.reset(seed)
        self.obs.append(obs.copy())
        return obs

    def step(self, actions):
        self.actions.append(np.array(actions))
        obs, rewards, terminations, truncations, finished = self.envs.step(actions)
        self.obs.append(obs.copy())
        self.rewards.append(np.array(rewards, np.float32))
        self.ended.append(np.logical_or(terminations, truncations))
        return obs, rewards, terminations, truncations, finished

    def __getattr__(self, name):
        return getattr(self.envs, name)


def watched_update(monkeypatch, tmp_path, policy, seeds, first_seed, **kw):
    """One iteration of train() with its batched pass's old log-probs and values offset (LOGPROB_OFFSETS,
    VALUE_OFFSETS), watched: the env's outputs, the batched pass (actor input, samples, log-probs, critic
    input and output), each seed's initial parameters (FlatAdam's modules) and final ones (--save-model)."""
    seen = {}

    def offsets(pattern, shape):
        return torch.tensor(pattern, dtype=torch.float32).repeat(shape[1] // len(pattern) + 1)[: shape[1]]

    class WatchedMLP(pc.PackedMLP):
        def __init__(self, stacked, prefix):
            super().__init__(stacked, prefix)
            self.prefix = prefix

        def __call__(self, x):
            y = super().__call__(x)
            if not torch.is_grad_enabled() and self.prefix not in seen:  # the batched pass after the rollout
                if self.prefix == "critic":
                    y = y + offsets(VALUE_OFFSETS, y.shape)[None, :, None]
                seen[self.prefix] = (x.clone(), y.clone())
            return y

    cls = HEADS[policy]
    original_log_prob, original_init = cls.log_prob, pc.FlatAdam.__init__

    def log_prob(self, out, sample):
        logp = original_log_prob(self, out, sample)
        if not torch.is_grad_enabled() and "log_prob" not in seen:
            logp = logp + offsets(LOGPROB_OFFSETS, logp.shape)
            seen["log_prob"] = (sample.clone(), logp.clone())
        return logp

    def init(self, modules, *a, **k):
        seen["initial"] = [{k: v.clone() for k, v in m.state_dict().items()} for m in modules]
        original_init(self, modules, *a, **k)

    def make_envs(*a, **k):
        seen["envs"] = RecordingEnvs(original_make_envs(*a, **k))
        return seen["envs"]

    original_make_envs = pc.make_envs
    with monkeypatch.context() as m:
        m.setattr(pc, "make_envs", make_envs)
        m.setattr(pc, "PackedMLP", WatchedMLP)
        m.setattr(cls, "log_prob", log_prob)
        m.setattr(pc.FlatAdam, "__init__", init)
        summaries = train_quietly(tmp_path, policy=policy, seed=first_seed, num_seeds=seeds,
                                  exp_name="u{seed}", **kw)  # fmt: skip
    assert all(s["status"] == "complete" for s in summaries)
    seen["final"] = [
        torch.load(os.path.join(tmp_path, s["run_dir"], "agent.cleanrl_model")) for s in summaries
    ]
    return seen


@pytest.mark.parametrize(
    "policy, seeds, ent_coef",
    [(p, s, 0.0) for p in HEADS for s in (1, 3)] + [("gaussian", 1, 0.01), ("sa-tgaussian", 3, 0.01)],
)
def test_one_update_is_the_plain_reference_update(tmp_path, monkeypatch, policy, seeds, ent_coef):
    first_seed = 4
    k = seeds // 2  # the lone seed, or the middle seed of the pack
    seed = first_seed + k
    seen = watched_update(monkeypatch, tmp_path, policy, seeds, first_seed, ent_coef=ent_coef, **UPDATE)
    args = pc.Args(policy=policy, ent_coef=ent_coef, **UPDATE)
    T, E = args.num_steps, args.num_envs
    B = T * E

    # The seed's rollout as its env returned it, in CleanRL's storage: obs[t] the observation acted on at
    # step t, dones[t] whether an episode ended just before it, next_obs / next_done after the last step.
    envs, rows = seen["envs"], slice(k * E, (k + 1) * E)
    every_obs = np.stack(envs.obs)[:, rows]  # (T + 1, E, obs_dim)
    ended = np.stack(envs.ended)[:, rows].astype(np.float32)
    dones = np.concatenate([np.zeros((1, E), np.float32), ended[:-1]])
    assert ended.sum() >= 4 and 0 < ended[:-1].sum()  # episodes end inside the rollout (20-step limit)
    obs_dim = every_obs.shape[-1]

    # The trainer's batched pass on that rollout, in CleanRL's layout (row t * E + env)
    actor_in, _ = seen["actor"]
    critic_in, critic_out = seen["critic"]
    samples, logprobs = seen["log_prob"]
    assert torch.equal(actor_in[k], torch.from_numpy(every_obs[:T].reshape(B, obs_dim)))
    assert torch.equal(critic_in[k], torch.from_numpy(every_obs.reshape(B + E, obs_dim)))
    agent = plain_agent(policy, seed, obs_dim, samples.shape[-1])
    head = agent.head
    actions = np.stack(envs.actions)[:, rows].reshape(B, -1)
    torch.testing.assert_close(head.env_action(samples[k]), torch.from_numpy(actions), rtol=0, atol=1e-6)

    # The initial parameters are CleanRL's for the seed (torch.manual_seed(seed), then the networks)
    initial = agent.trainer_state()
    assert initial.keys() == seen["initial"][k].keys()
    for name, value in initial.items():
        assert torch.equal(value, seen["initial"][k][name]), name
    # ... and the batched pass's values and old log-probs are those networks' (before the offsets)
    with torch.no_grad():
        b_obs = torch.from_numpy(every_obs[:T].reshape(B, obs_dim))
        plain_values = agent.critic(torch.from_numpy(every_obs.reshape(B + E, obs_dim))).view(-1)
        plain_logprobs = head.log_prob(agent.actor_mean(b_obs), samples[k])
    value_offsets = torch.tensor(VALUE_OFFSETS * (B + E))[: B + E]
    logprob_offsets = torch.tensor(LOGPROB_OFFSETS * B)[:B]
    torch.testing.assert_close(critic_out[k].view(-1) - value_offsets, plain_values, rtol=0, atol=1e-5)
    torch.testing.assert_close(logprobs[k] - logprob_offsets, plain_logprobs, rtol=0, atol=1e-5)

    values = critic_out[k].view(-1).numpy()
    batch = {
        "obs": every_obs[:T], "samples": samples[k].reshape(T, E, -1).numpy(),
        "logprobs": logprobs[k].reshape(T, E).numpy(), "rewards": np.stack(envs.rewards)[:, rows],
        "dones": dones, "values": values[:B].reshape(T, E), "next_value": values[B:], "next_done": ended[-1],
    }  # fmt: skip
    reference_update(agent, batch, args, seed)

    final, moved = seen["final"][k], 0.0
    assert final.keys() == initial.keys()
    for name, value in agent.trainer_state().items():
        torch.testing.assert_close(
            final[name], value, rtol=0, atol=1e-5, msg=lambda m, name=name: f"{name}: {m}"
        )
        moved = max(moved, (value - initial[name]).abs().max().item())
    assert moved > 1e-3  # the update did move the parameters (by up to lr * steps = 2.4e-3)
