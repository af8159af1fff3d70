"""Environments for ppo_continuous.py: the wrapper stack, same-step vector envs, aBAR bookkeeping.

CleanRL's make_env, with RescaleAction to [-1, 1] in place of ClipAction, and vector envs that reset an
env in the same step that ends its episode (gymnasium 1.x resets on the next step by default, which
would store one junk transition per episode). `--env-backend gym` steps gymnasium envs one after
another; `--env-backend envpool` steps MuJoCo tasks in envpool's C++ threads. Either way every env has
its own normalisation statistics, as in CleanRL.
"""

import ctypes.util
import importlib
import os
import re
import sys

import gymnasium as gym
import numpy as np

import toy_envs  # noqa: F401  (registers ToyTarget-v0 and ToyTargetBound-v0)


class ConfigError(ValueError):
    """Bad input (flags, env id, action space): the message names the fix; the CLI prints it alone."""


# ----------------------------------------------------------------------------------------------------
# Environments
# ----------------------------------------------------------------------------------------------------
ABAR_THRESHOLD = 0.99
"""An env action component counts as a boundary action when |a| > 0.99 (the paper's aBAR)."""

# Env-id prefixes whose environments another package registers on import: (modules, how to install).
ENV_PROVIDERS = {
    "dm_control/": (("shimmy", "dm_control"), 'pip install -e ".[dmc]" (dm-control and shimmy)'),
    "h1hand-": (
        ("humanoid_bench",),
        "install humanoid_bench from its repository (carlosferrazza/humanoid-bench)",
    ),
}


def at_bound(action):
    """Boundary-action indicator of an env action in [-1, 1] (numpy or torch)."""
    return abs(action) > ABAR_THRESHOLD


class RecordBoundaryRate(gym.Wrapper):
    """Adds the episode's aBAR (fraction of action components at a bound) to RecordEpisodeStatistics' info."""

    def __init__(self, env):
        super().__init__(env)
        self._at_bound = self._components = 0

    def reset(self, **kwargs):
        self._at_bound = self._components = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._at_bound += int(np.count_nonzero(at_bound(action)))
        self._components += action.size
        if "episode" in info:
            info["episode"]["abar"] = self._at_bound / self._components
        return obs, reward, terminated, truncated, info


def one_sample_update(mean, var, count, x):
    """gymnasium's running mean/variance update (update_mean_var_count_from_moments) for one sample x.

    For one sample the batch mean is the sample and the batch variance 0, so the parallel update reduces
    to the few ops below, with the same results bit for bit (tests/test_train.py checks it). The ops
    broadcast, so the same lines update per-env statistics, one row per env, from one sample per env.
    """
    delta = x - mean
    tot_count = count + 1
    mean = mean + delta / tot_count
    var = (var * count + np.square(delta) * count / tot_count) / tot_count
    return mean, var, tot_count


class OneSampleRunningMeanStd(gym.wrappers.utils.RunningMeanStd):
    """gymnasium's RunningMeanStd with a short path for the single sample an env step gives it.

    np.mean and np.var of one row cost ~20 us a call on this CPU, and NormalizeObservation and
    NormalizeReward each call update() every step.
    """

    def update(self, x):
        if len(x) != 1:
            return super().update(x)
        self.mean, self.var, self.count = one_sample_update(self.mean, self.var, self.count, x[0])


def make_raw_env(env_id: str, **kwargs) -> gym.Env:
    """gym.make (kwargs: its own, e.g. render_mode) with errors that name the fix, and the action-space
    checks this trainer needs."""
    prefix = next((p for p in ENV_PROVIDERS if env_id.startswith(p)), None)
    if prefix:  # importing the provider registers its envs (CleanRL does this for dm_control)
        modules, fix = ENV_PROVIDERS[prefix]
        try:
            gym.register_envs(tuple(importlib.import_module(m) for m in modules))
        except ImportError as e:
            raise ConfigError(
                f"environment {env_id!r} needs a package that is not installed ({e}): {fix}"
            ) from e
    try:
        env = gym.make(env_id, **kwargs)
    except gym.error.UnregisteredEnv as e:
        raise ConfigError(
            f"unknown environment {env_id!r}: {e} (gymnasium.pprint_registry() lists the known ids)"
        ) from e
    except ImportError as e:
        if "mujoco<3" not in str(e):
            raise
        import mujoco

        newer = env_id.replace("-v4", "-v5")
        raise ConfigError(
            f"{env_id} runs only on mujoco<3 and mujoco {mujoco.__version__} is installed "
            "(gymnasium refuses it). "
            f'Fix: pip install "mujoco<3" (wheels exist for Python <= 3.11; this is Python '
            f"{sys.version_info.major}.{sys.version_info.minor}), or train on {newer} instead; "
            f"this trainer does not swap tasks silently."
        ) from e
    try:
        check_action_space(env_id, env.action_space)
    except ConfigError:
        env.close()
        raise
    return env


def check_action_space(env_id: str, space: gym.Space) -> None:
    if not isinstance(space, gym.spaces.Box):
        raise ConfigError(
            f"{env_id} has a {type(space).__name__} action space: this trainer needs a continuous Box space"
        )
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        raise ConfigError(
            f"{env_id}'s action space {space} is unbounded: "
            "the heads need finite bounds to rescale to [-1, 1]"
        )


VIDEO_FIX = 'pip install -e ".[video]"'


def headless_gl() -> str | None:
    """MUJOCO_GL for rendering without a display, unless the user has chosen one: EGL where libEGL is
    installed (Mesa's renders on a CPU-only machine), else OSMesa. Without it, gymnasium tries GLFW first,
    which needs a display. Only the library's presence is probed: loading a backend in this process would
    fix PyOpenGL's platform, and a failed EGL probe could then not fall back to OSMesa."""
    if "MUJOCO_GL" not in os.environ:
        for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
            if ctypes.util.find_library(library):
                os.environ["MUJOCO_GL"] = backend
                break
    return os.environ.get("MUJOCO_GL")


def recorded(env_id: str, video_dir: str, name_prefix: str, episode_trigger=None) -> gym.Env:
    """The raw env under gymnasium's RecordVideo (mp4 files in video_dir; by default on its capped cubic
    schedule, episodes 0, 1, 8, 27, ..., 1000, 2000, ..., which is CleanRL's)."""
    try:
        import moviepy  # noqa: F401  (RecordVideo's encoder; checked here to name this project's extra)
    except ImportError as e:
        raise ConfigError(f"--capture-video needs moviepy, which is not installed ({e}): {VIDEO_FIX}") from e
    headless_gl()
    env = make_raw_env(env_id, render_mode="rgb_array")
    if "rgb_array" not in env.metadata.get("render_modes", []):
        env.close()
        raise ConfigError(f"{env_id} renders no rgb_array frames, so --capture-video cannot record it: "
                          "choose a task that renders (the MuJoCo and dm_control ones do)")  # fmt: skip
    return gym.wrappers.RecordVideo(env, video_dir, episode_trigger, name_prefix=name_prefix)


def make_env(env_id: str, gamma: float, video_dir: str | None = None, name_prefix: str = "rl-video",
             episode_trigger=None):  # fmt: skip
    """CleanRL's wrapper stack, with RescaleAction to [-1, 1] where CleanRL has ClipAction; with video_dir,
    the raw env's episodes are recorded there (recorded()), as CleanRL records them.

    No ClipAction: in gymnasium 1.x it turns the action space into (-inf, inf), and the head already maps
    its sample into [-1, 1] (clip, tanh, bounded support, ...). The bounds are read from the raw env.
    """

    def thunk():
        if video_dir is None:
            env = make_raw_env(env_id)
        else:
            env = recorded(env_id, video_dir, name_prefix, episode_trigger)
        env = gym.wrappers.FlattenObservation(env)  # deal with dm_control's Dict observation space
        env = gym.wrappers.RecordEpisodeStatistics(env)
        # The paper: l = -1, u = 1 for all tasks (float32 bounds, so gymnasium does not warn of a cast).
        env = gym.wrappers.RescaleAction(env, np.float32(-1), np.float32(1))
        env = RecordBoundaryRate(env)  # sees the [-1, 1] action the head produced
        env = gym.wrappers.NormalizeObservation(env)
        env.obs_rms.__class__ = OneSampleRunningMeanStd  # same statistics, a faster update
        # The clips are np.clip's, written as the array method and as min/max of a float: np.clip's own
        # dispatch costs ~3 us a call here, twice a step.
        env = gym.wrappers.TransformObservation(env, lambda obs: obs.clip(-10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        env.return_rms.__class__ = OneSampleRunningMeanStd
        env = gym.wrappers.TransformReward(env, lambda reward: min(max(reward, -10.0), 10.0))
        return env

    return thunk


class SameStepVectorEnv:
    """num_envs environments stepped in turn, each reset in the same step that ends its episode.

    This is gymnasium's SyncVectorEnv with autoreset_mode=SAME_STEP, cut down to what the loop uses.
    Same-step, because gymnasium 1.x defaults to next-step autoreset: the step after an episode ends
    ignores the action and returns reward 0 and the reset observation, so a loop written for the old API
    stores one junk transition per episode. Here every step is a real transition: the step that ends an
    episode returns the next episode's first observation and the finished episode's statistics. Not
    SyncVectorEnv itself, because its per-step info merging makes the wrapped env's step 25% slower at
    one env (~35 us a step here) and 12% at 8 envs (benchmarks/bench_vec.py).
    """

    def __init__(self, env_fns):
        self.envs = [fn() for fn in env_fns]
        self.num_envs = len(self.envs)
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self._obs = np.zeros((self.num_envs,) + self.single_observation_space.shape, np.float32)

    def reset(self, seed: int) -> np.ndarray:
        """Env i is seeded with seed + i, as SyncVectorEnv does."""
        for i, env in enumerate(self.envs):
            self._obs[i] = env.reset(seed=seed + i)[0]
        return self._obs

    def step(self, actions: np.ndarray):
        """Returns (obs, rewards, terminations, truncations, finished); finished lists (env index,
        RecordEpisodeStatistics' "episode" info) of the episodes that ended in this step. The returned obs
        array is reused by the next step: copy it before stepping again."""
        rewards = np.zeros(self.num_envs, np.float32)
        terminations = np.zeros(self.num_envs, bool)
        truncations = np.zeros(self.num_envs, bool)
        finished = []
        for i, env in enumerate(self.envs):
            obs, rewards[i], terminations[i], truncations[i], info = env.step(actions[i])
            if terminations[i] or truncations[i]:
                # The final observation is dropped: CleanRL does not bootstrap truncated episodes either.
                finished.append((i, info["episode"]))
                obs, _ = env.reset()
            self._obs[i] = obs
        return self._obs, rewards, terminations, truncations, finished

    def obs_rms(self, i: int) -> gym.wrappers.utils.RunningMeanStd:
        """Env i's observation statistics (each env has its own, as in CleanRL)."""
        return find_wrapper(self.envs[i], gym.wrappers.NormalizeObservation).obs_rms

    def close(self):
        for env in self.envs:
            env.close()


ENVPOOL_FIX = 'pip install -e ".[envpool]", or use --env-backend gym'
# The version this backend is tested with: its gymnasium 1.x API, and the reset of some env ids in sync mode.
ENVPOOL_MIN_VERSION = (1, 2)


def import_envpool():
    """The envpool module, or a ConfigError that names the fix (it is an optional extra)."""
    try:
        import envpool
    except Exception as e:  # not installed, or built against another numpy or gymnasium (fails on import)
        raise ConfigError(f"--env-backend envpool needs the envpool package, which does not import ({e}): "
                          f"{ENVPOOL_FIX}") from e  # fmt: skip
    version = getattr(envpool, "__version__", "0")
    if tuple(int(part) for part in re.findall(r"\d+", version)[:2]) < ENVPOOL_MIN_VERSION:
        raise ConfigError(
            f"envpool {version} is installed; --env-backend envpool needs envpool >= "
            f"{'.'.join(map(str, ENVPOOL_MIN_VERSION))}: {ENVPOOL_FIX}"
        )
    return envpool


class EnvPoolVectorEnv:
    """num_envs copies of a task stepped by envpool in C++ threads, seen by the loop as SameStepVectorEnv.

    make_env's wrappers, done here in numpy over all envs at once: actions rescaled from [-1, 1] (the same
    gymnasium function as RescaleAction), episode return, length and aBAR, observations and rewards
    normalised (gymnasium's arithmetic, one_sample_update, in float64 as gymnasium's is for MuJoCo's
    float64 observations) and clipped at 10. The statistics are per env, one row each, as each of
    SameStepVectorEnv's envs has its own wrappers (CleanRL's semantics); tests/test_train.py checks this
    class against SameStepVectorEnv on the same envs. envpool itself resets an env on the step after its
    episode ends, which would store a junk transition; here the step that ends an episode resets that env
    at once (envpool's reset of those env ids), as SameStepVectorEnv does.
    """

    def __init__(self, env_id: str, num_envs: int, gamma: float):
        self.envpool = import_envpool()
        if env_id not in self.envpool.list_all_envs():
            raise ConfigError(f"envpool has no task {env_id!r} (its MuJoCo tasks are the gymnasium ids, e.g. "
                              "HalfCheetah-v4): use --env-backend gym")  # fmt: skip
        spec = self.envpool.make_spec(env_id)
        check_action_space(env_id, spec.gymnasium_action_space)
        # The bounds are read from the task, as make_env does, and the head's [-1, 1] mapped onto them
        # (bounds in the space's dtype, so gymnasium does not warn of a cast).
        space = spec.gymnasium_action_space
        one = space.dtype.type(1)
        _, _, self._to_env = gym.wrappers.utils.rescale_box(space, -one, one)
        self.env_id, self.num_envs, self.gamma = env_id, num_envs, gamma
        self.pool = None  # envpool seeds its envs when it makes them: made in reset(seed)
        obs_shape = (int(np.prod(spec.gymnasium_observation_space.shape)),)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, obs_shape, np.float32)
        self.single_action_space = gym.spaces.Box(np.float32(-1), np.float32(1), space.shape, np.float32)
        # RunningMeanStd's initial statistics (count 1e-4), one row per env.
        self.obs_mean = np.zeros((num_envs,) + obs_shape)
        self.obs_var = np.ones((num_envs,) + obs_shape)
        self.obs_count = np.full((num_envs, 1), 1e-4)
        self.ret_mean, self.ret_var = np.zeros(num_envs), np.ones(num_envs)
        self.ret_count = np.full(num_envs, 1e-4)
        self.discounted_reward = np.zeros(num_envs)
        self.episode_return = np.zeros(num_envs)
        self.episode_length = np.zeros(num_envs, int)
        self.episode_at_bound = np.zeros(num_envs, int)

    def _normalize_obs(self, obs: np.ndarray, ids) -> np.ndarray:
        """NormalizeObservation (epsilon 1e-8) and the clip at 10, for the envs ids (a slice or indices)."""
        obs = obs.reshape(len(obs), -1)  # as FlattenObservation
        mean, var, count = one_sample_update(self.obs_mean[ids], self.obs_var[ids], self.obs_count[ids], obs)
        self.obs_mean[ids], self.obs_var[ids], self.obs_count[ids] = mean, var, count
        return np.float32((obs - mean) / np.sqrt(var + 1e-8)).clip(-10, 10)

    def _reset_episodes(self, ids) -> None:
        self.episode_return[ids] = 0.0
        self.episode_length[ids] = 0
        self.episode_at_bound[ids] = 0

    def reset(self, seed: int) -> np.ndarray:
        """Env i is seeded with seed + i, as envpool (and SyncVectorEnv) do."""
        if self.pool is not None:
            self.pool.close()
        self.pool = self.envpool.make(self.env_id, env_type="gymnasium", num_envs=self.num_envs, seed=seed)
        obs, _ = self.pool.reset()
        self._reset_episodes(slice(None))
        return self._normalize_obs(obs, slice(None))

    def step(self, actions: np.ndarray):
        """As SameStepVectorEnv.step."""
        obs, reward, terminations, truncations, _ = self.pool.step(self._to_env(actions))
        reward = reward.astype(np.float64)
        # RecordEpisodeStatistics (the raw reward) and RecordBoundaryRate (the [-1, 1] action).
        self.episode_return += reward
        self.episode_length += 1
        self.episode_at_bound += np.count_nonzero(at_bound(actions), axis=1)
        ended = np.flatnonzero(terminations | truncations)
        finished = [
            (i, {"r": self.episode_return[i], "l": self.episode_length[i],
                 "abar": self.episode_at_bound[i] / (self.episode_length[i] * actions[i].size)})
            for i in ended
        ]  # fmt: skip
        obs = self._normalize_obs(obs, slice(None))
        # NormalizeReward: the reward over the running std of a discounted return that only termination ends.
        self.discounted_reward = self.discounted_reward * self.gamma * (1 - terminations) + reward
        self.ret_mean, self.ret_var, self.ret_count = one_sample_update(
            self.ret_mean, self.ret_var, self.ret_count, self.discounted_reward
        )
        reward = (reward / np.sqrt(self.ret_var + 1e-8)).clip(-10.0, 10.0).astype(np.float32)
        if len(ended):
            # The final observation is dropped, as SameStepVectorEnv drops it.
            reset_obs, _ = self.pool.reset(ended.astype(np.int32))
            self._reset_episodes(ended)
            obs[ended] = self._normalize_obs(reset_obs, ended)
        return obs, reward, terminations, truncations, finished

    def obs_rms(self, i: int) -> gym.wrappers.utils.RunningMeanStd:
        """Env i's observation statistics, as the RunningMeanStd that SameStepVectorEnv.obs_rms returns."""
        rms = gym.wrappers.utils.RunningMeanStd(shape=self.single_observation_space.shape)
        rms.mean, rms.var = self.obs_mean[i].copy(), self.obs_var[i].copy()
        rms.count = float(self.obs_count[i, 0])
        return rms

    def close(self):
        if self.pool is not None:
            self.pool.close()


def make_envs(env_id: str, num_envs: int, gamma: float, backend: str = "gym", video_dir: str | None = None):
    """The vector env of --env-backend; with video_dir, env 0's episodes are recorded there (CleanRL's)."""
    if backend == "gym":
        return SameStepVectorEnv(
            [make_env(env_id, gamma, video_dir if i == 0 else None) for i in range(num_envs)]
        )
    if backend == "envpool":
        if video_dir is not None:
            raise ConfigError(
                "--capture-video records gymnasium's env 0, and envpool's envs do not render: use "
                "--env-backend gym, or train with --save-model and record afterwards with "
                "`python evaluate.py RUN_DIR --capture-video` (gymnasium's env, for either backend)"
            )
        return EnvPoolVectorEnv(env_id, num_envs, gamma)
    raise ConfigError(f"unknown --env-backend {backend!r}: choose gym or envpool")


def find_wrapper(env: gym.Env, cls: type) -> gym.Env:
    while not isinstance(env, cls):
        env = env.env
    return env
