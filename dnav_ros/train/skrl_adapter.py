"""The two pieces skrl needs: the simulator as an skrl env and the D-Nav network as its model."""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium
import numpy as np
import torch
from skrl.envs.wrappers.torch.base import Wrapper
from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
from torch import Tensor

from dnav_ros.expert.privileged import privileged_state, state_size
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.network import DNavNetwork
from dnav_ros.sim.env import NavEnv, StepResult
from dnav_ros.sim.parallel import ParallelNavEnv
from dnav_ros.train.layout import ObservationLayout
from dnav_ros.train.split import Split


class EpisodeStats:
    """Rolling outcome of the last finished episodes, for the log line and TensorBoard."""

    def __init__(self, window: int = 200) -> None:
        self.returns: deque[float] = deque(maxlen=window)
        self.success: deque[float] = deque(maxlen=window)
        self.collision: deque[float] = deque(maxlen=window)
        self.episodes = 0

    def add(self, episodes: dict[str, Tensor]) -> None:
        self.returns.extend(episodes["return"].tolist())
        self.success.extend(episodes["success"].float().tolist())
        self.collision.extend(episodes["collision"].float().tolist())
        self.episodes += len(episodes["return"])

    def summary(self) -> dict[str, float]:
        def mean(values: deque[float]) -> float:
            return float(np.mean(values)) if values else float("nan")

        return {
            "episodes": self.episodes,
            "mean_return": mean(self.returns),
            "success_rate": mean(self.success),
            "collision_rate": mean(self.collision),
        }


N_NEAR = 8  # obstacles in the privileged critic's state


class SkrlNavEnv(Wrapper):
    """NavEnv (auto-resetting, batched) behind skrl's vectorised-env interface."""

    def __init__(self, env: NavEnv | ParallelNavEnv, success_value: float = 0.0,
                 privileged: bool = False) -> None:
        """``success_value``: added to the reward of a step that pays R_g, for learning only
        (TrainConfig.success_hold); the logged reward terms stay the simulator's.
        ``privileged``: :meth:`state` is the simulator's ground truth
        (:func:`~dnav_ros.expert.privileged.privileged_state`), for an asymmetric critic."""
        super().__init__(env)
        self.success_value = success_value
        self.layout = ObservationLayout(env.pcfg)
        self._observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.layout.size,))
        self._action_space = gymnasium.spaces.Box(-1.0, 1.0, (3,))
        self._state_space = (gymnasium.spaces.Box(-np.inf, np.inf, (state_size(N_NEAR),))
                             if privileged else None)
        self._state: Tensor | None = None
        self.stats = EpisodeStats()
        self.split = Split()  # the learner's wall time: simulator here, inference and update

    @property
    def num_envs(self) -> int:
        return self._env.batch_size

    @property
    def observation_space(self) -> gymnasium.Space:
        return self._observation_space

    @property
    def action_space(self) -> gymnasium.Space:
        return self._action_space

    @property
    def state_space(self) -> gymnasium.Space | None:
        return self._state_space

    def reset(self) -> tuple[Tensor, dict[str, Any]]:
        obs = self.layout.pack(self._env.reset())
        self._read_state()
        return obs, {}

    def _read_state(self) -> None:
        """The ground truth after a reset or step, in the simulator's own process or in each
        worker's. Where an episode just ended it is the next episode's first state, as the
        observation is (NavEnv resets in place), so skrl's bootstrap of a truncated episode
        values that state; at the 1,500-step horizon truncations are rare."""
        if self._state_space is None:
            return
        if isinstance(self._env, ParallelNavEnv):
            state = np.concatenate(self._env.call(privileged_state, N_NEAR))
        else:
            state = privileged_state(self._env, N_NEAR)
        self._state = torch.from_numpy(state).to(self.device)

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]:
        with self.split("simulator"):
            result = self._env.step(actions)
            self._read_state()
        info: dict[str, Any] = {}
        if result.episodes:
            self.stats.add(result.episodes)
            # Averaged by skrl over its write interval: TensorBoard curves of outcome rates.
            info["episode"] = {
                "Episode / success rate": result.episodes["success"].float().mean(),
                "Episode / collision rate": result.episodes["collision"].float().mean(),
                "Episode / return": result.episodes["return"].mean(),
            }
        info.setdefault("episode", {}).update(
            {f"Reward / {name}": term.mean() for name, term in result.terms.items()}
        )
        return (
            self.layout.pack(result.obs),
            self.learning_reward(result)[:, None],
            result.terminated[:, None],
            result.truncated[:, None],
            info,
        )

    def learning_reward(self, result: StepResult) -> Tensor:
        """The step's reward [B] for the learner: the simulator's plus ``success_value`` where
        the step paid R_g (arrival, after the crossing where that is required)."""
        if not self.success_value:
            return result.reward
        return result.reward + self.success_value * (result.terms["goal"] > 0)

    def state(self) -> Tensor | None:
        return self._state

    def render(self, *args: Any, **kwargs: Any) -> None:
        return None

    def close(self) -> None:
        self._env.close()


class PrivilegedValue(DeterministicMixin, Model):
    """An asymmetric critic: an MLP on the simulator's ground truth (skrl's ``states``), not on
    the observation; the policy stays the D-Nav network. Training only: the exported model
    never carries it."""

    def __init__(self, observation_space: gymnasium.Space, action_space: gymnasium.Space,
                 state_space: gymnasium.Space, device: torch.device, hidden: int = 256) -> None:
        Model.__init__(self, observation_space=observation_space, action_space=action_space,
                       state_space=state_space, device=device)
        DeterministicMixin.__init__(self, clip_actions=False, role="value")
        self.net = torch.nn.Sequential(
            torch.nn.Linear(state_space.shape[0], hidden), torch.nn.ELU(),
            torch.nn.Linear(hidden, hidden), torch.nn.ELU(),
            torch.nn.Linear(hidden, 1),
        ).to(device)

    def compute(self, inputs: dict[str, Any], role: str = "") -> tuple[Tensor, dict[str, Any]]:
        return self.net(inputs["states"]), {}


class PolicyValueModel(GaussianMixin, DeterministicMixin, Model):
    """DNavNetwork as one skrl model with two roles: Gaussian policy and deterministic value.

    The trunk is shared, as in D-NAV; the value pass reuses the policy pass's output when skrl
    asks for both on the same observations (it does, in every act and update step).
    """

    def __init__(
        self,
        observation_space: gymnasium.Space,
        action_space: gymnasium.Space,
        device: torch.device,
        pcfg: PerceptionConfig,
        ncfg: NetworkConfig,
    ) -> None:
        Model.__init__(
            self, observation_space=observation_space, action_space=action_space, device=device
        )
        GaussianMixin.__init__(self, clip_actions=True, role="policy")
        DeterministicMixin.__init__(self, clip_actions=False, role="value")
        self.network = DNavNetwork(pcfg, ncfg)
        self.layout = ObservationLayout(pcfg)
        self._cached: tuple[Tensor, Tensor] | None = None

    def act(self, inputs: dict[str, Any], *, role: str = "") -> tuple[Tensor, dict[str, Any]]:
        if role == "policy":
            return GaussianMixin.act(self, inputs, role=role)
        return DeterministicMixin.act(self, inputs, role=role)

    def compute(self, inputs: dict[str, Any], role: str = "") -> tuple[Tensor, dict[str, Any]]:
        observations = inputs["observations"]
        if role == "policy":
            mean, value = self.network(*self.layout.unpack(observations))
            self._cached = (observations, value)
            return mean, {"log_std": self.network.log_std}
        if self._cached is not None and self._cached[0] is observations:
            value = self._cached[1]
        else:
            _, value = self.network(*self.layout.unpack(observations))
        self._cached = None
        return value, {}
