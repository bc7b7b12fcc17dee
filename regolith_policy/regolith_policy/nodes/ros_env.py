"""The excavation environment through the node graph: the same dict API as the in-process
`regolith_policy.env.ExcavationEnv` (and, wrapped in `regolith_policy.gym_env.GymVectorEnv`, the
same gymnasium API), so one agent trains or acts either way.

It takes the policy node's place in a running graph: a lockstep simulator and a controller with
command_lockstep, e.g.

    ros2 run regolith_bringup graph ros2_ws/src/regolith_bringup/config/graph.yaml \\
        --set policy.enabled=false --set simulator.episodes=0 --set simulator.wait_for_subscribers=3

(3 = controller + recorder + this environment). Inside, a `PolicyNode` (the policy node's own code:
same observation from joint_states + ee_pose + tool/geometry, same action-to-command mapping, same
stamps) acts through an agent that hands each observation to `step()` and waits for its action; a
second callback group takes reward_terms and regolith/metrics. The simulator waits for every
command (lockstep), so the graph runs exactly as fast as the caller steps it.

One transition: `step(action)` sends the command answering the last observation (tick t) and
returns the observation of tick t + 20 ms with the reward_terms of that control step and the
action-rate term of its action (penalty/action_rate: computed here, where the actions are; the
simulator does not read them). At an
episode's end (regolith/metrics with episode_done at the step's end) the simulator starts the next
episode at once and never publishes the final state, so the last transition repeats the previous
observation with the final reward and is_last; the next `step()` ignores its action and returns the
new episode's first observation (is_first, reward 0), as the in-process environment does.
`reset(seed)` asks the simulator for a new episode (reset_episode service) with this seed, tool and
terrain. Needs rclpy; the learning core does not import this module.

Lockstep makes one run of the graph deterministic, and a reset reproduces its episode exactly,
whenever it comes (tests/test_ros_env.py). Two races of the first reset after a graph start are
closed: a reset during the simulator's start-up wait starts its episode only after the wait (its
tool geometry used to reach the controller late), and the command answering the auto-started
episode's first state, which this environment sends as a hold while it resets, is dropped by the
controller when it comes after the new episode's tool (it used to prime the fresh controller: the
episode drifted by ~2e-3 in 1 of 12-24 starts). The policy node takes a waiting tool geometry
before waiting states, so the new episode's first state is its first observation (in 2 of 8 starts
it went out as a later one and this environment waited for an episode end that never came).
"""

from __future__ import annotations

import atexit
import queue
import threading
import time

import numpy as np

from regolith_contract.rewards import METRIC_NAMES, REWARD_TERMS
from regolith_policy.env import action_space, depth_key, observation_space
from regolith_sim.task import ActionRate, with_action_rate


class GraphTimeout(RuntimeError):
    """The graph did not answer in time (simulator or controller not running, or not in lockstep)."""


class _HandOver:
    """The PolicyNode's agent: gives each observation to the environment and waits for its action."""

    def __init__(self, action_dim: int, timeout: float):
        self.action_dim, self.timeout = action_dim, timeout
        self.observations: queue.Queue = queue.Queue()
        self.actions: queue.Queue = queue.Queue()
        self.closed = threading.Event()
        self.idle = threading.Event()  # no act() in progress
        self.idle.set()

    def reset(self) -> None:
        pass  # the node calls it at each episode's first state; the environment learns of episodes from /episode

    def act(self, obs) -> np.ndarray:
        self.idle.clear()
        try:
            self.observations.put(obs)
            deadline = time.monotonic() + self.timeout
            while not self.closed.is_set() and time.monotonic() < deadline:
                try:
                    return self.actions.get(timeout=0.1)
                except queue.Empty:
                    continue
            return np.zeros(self.action_dim)  # closing or abandoned: hold still (zero displacement)
        finally:
            self.idle.set()


class RosExcavationEnv:
    num_envs = 1

    def __init__(self, mode: str = "adaptive", seed: int | None = None, tool: str = "", terrain: str = "",
                 timeout: float = 30.0, node_name: str = "ros_env", parameters: dict | None = None,
                 visual: bool = False):
        """`visual`: the observation also holds the depth cameras' images (depth0, depth1, as in the
        in-process environment), which the graph must render at every control tick
        (config/visual.yaml or config/train_visual.yaml)."""
        import rclpy
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter

        from regolith_msgs.msg import Episode, ExcavationMetrics, RewardTerms
        from regolith_msgs.srv import ResetEpisode
        from regolith_policy.nodes.policy import PolicyNode
        from regolith_ros.episodes import EpisodeAnnouncements, sim_now_ns
        from regolith_ros.qos import LATCHED_QOS, STATE_QOS
        from regolith_ros.stamps import stamp_to_ns

        self._stamp_to_ns = stamp_to_ns
        self._owns_context = not rclpy.ok()
        if self._owns_context:
            rclpy.init()
        self.seed, self.tool, self.terrain, self.timeout = seed, tool, terrain, timeout
        overrides = [Parameter("mode", value=mode)] + [Parameter(k, value=v) for k, v in (parameters or {}).items()]
        from regolith_contract.actions import ACTION_DIM, parse_mode
        self.action_dim = ACTION_DIM[parse_mode(mode)]
        self._agent = _HandOver(self.action_dim, timeout)
        from regolith_sim.render.camera import default_cameras
        self.cameras = default_cameras() if visual else ()
        # the policy node's code subscribes to the cameras for an agent whose inputs name them
        self._agent.keys = ("proprio", *(depth_key(i) for i in range(len(self.cameras))))
        self.node = PolicyNode(agent=self._agent, node_name=node_name, parameter_overrides=overrides)
        self.period_ns = self.node.period_ns
        group = MutuallyExclusiveCallbackGroup()  # not blocked while the agent waits for an action
        self._lock = threading.Condition()
        self._terms: dict[int, dict] = {}
        self._done: dict[int, dict] = {}
        self._episodes: dict[int, dict] = {}  # start stamp -> id and seed, from the latched /episode
        self._sim_now_ns = sim_now_ns
        self._announcements = EpisodeAnnouncements()  # garbage /episode is rejected (fed the reward stamps)
        self.node.create_subscription(RewardTerms, "reward_terms", self._on_reward, STATE_QOS, callback_group=group)
        self.node.create_subscription(ExcavationMetrics, "regolith/metrics", self._on_metrics, STATE_QOS,
                                      callback_group=group)
        self.node.create_subscription(Episode, "episode", self._on_episode, LATCHED_QOS, callback_group=group)
        self._reset_client = self.node.create_client(ResetEpisode, "reset_episode", callback_group=group)
        self._reset_type = ResetEpisode
        self._executor = MultiThreadedExecutor(num_threads=3)
        self._executor.add_node(self.node)
        self._spinning = threading.Event()
        self._spinning.set()
        self._spin = threading.Thread(target=self._spin_loop, daemon=True)
        self._spin.start()
        # A script that ends by an exception never calls close(): rclpy's threads still running at
        # interpreter exit then abort the process (std::terminate, exit code 134) over the traceback.
        self._closed = False
        atexit.register(self.close)
        self._current = None  # the observation waiting for its action
        # /reward_terms has the simulator's terms; the action-rate one is this environment's (it has
        # the actions), added to each transition's terms and reward
        self._action_rate = ActionRate(1)
        self._held_first = None  # a new episode's first observation that came before the old one's end
        self._needs_reset = True
        self.infos: list[dict] = [{}]

    def _spin_loop(self) -> None:
        while self._spinning.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    # --------------------------------------------------------------------------- spaces, like ExcavationEnv
    @property
    def single_observation_space(self):
        return observation_space(self.cameras)

    @property
    def single_action_space(self):
        return action_space(self.action_dim)

    # --------------------------------------------------------------------------- topic callbacks
    def _on_reward(self, msg) -> None:
        t = self._stamp_to_ns(msg.header.stamp)
        with self._lock:
            self._terms[t] = dict(zip(msg.names, msg.values))
            self._announcements.state(t)
            self._lock.notify_all()

    def _on_episode(self, msg) -> None:
        with self._lock:
            try:
                start = self._announcements.take(msg, self._sim_now_ns(self.node.get_clock()))
            except ValueError as err:  # garbage: it would end the wait for a genuine one early
                self.node.get_logger().error(str(err))
                return
            self._episodes[start] = {"episode_id": msg.episode_id, "seed": msg.seed}
            while len(self._episodes) > 16:
                self._episodes.pop(min(self._episodes))
            self._lock.notify_all()

    def _starts_episode(self, obs) -> dict | None:
        """The episode whose first state obs is (its id and seed), None for a later state. Waits
        for the /episode of obs's episode when none starting at or after it is known yet (the
        simulator publishes it before the episode's first state, but on another topic)."""
        with self._lock:
            if not self._lock.wait_for(lambda: self._episodes and max(self._episodes) >= obs.stamp_ns,
                                       timeout=self.timeout):
                raise GraphTimeout(f"no /episode for t={obs.stamp_ns * 1e-9:.3f} s or later within {self.timeout} s")
            return self._episodes.get(obs.stamp_ns)

    def _on_metrics(self, msg) -> None:
        if not msg.episode_done:
            return
        t = self._stamp_to_ns(msg.header.stamp)
        with self._lock:
            self._done[t] = {"episode_id": msg.episode_id, **{key: getattr(msg, key) for key in METRIC_NAMES}}
            self._lock.notify_all()

    # --------------------------------------------------------------------------- the API
    def _next_observation(self):
        try:
            return self._agent.observations.get(timeout=self.timeout)
        except queue.Empty:
            raise GraphTimeout(f"no observation within {self.timeout} s: is a lockstep simulator and a "
                               "controller with command_lockstep running?") from None

    def _answer(self, action: np.ndarray) -> None:
        self._agent.actions.put(np.asarray(action, dtype=np.float64).reshape(self.action_dim))
        self._current = None

    def reset(self, seed: int | None = None) -> dict:
        """A new episode (seed: this one, else the constructor's, else a fresh draw)."""
        seed = self.seed if seed is None else seed
        # release the graph so the reset can go through
        if self._current is not None:
            self._answer(np.zeros(self.action_dim))
        if self._held_first is not None:
            self._agent.actions.put(np.zeros(self.action_dim))
            self._held_first = None
        if not self._reset_client.wait_for_service(timeout_sec=self.timeout):
            raise GraphTimeout(f"no reset_episode service within {self.timeout} s")
        request = self._reset_type.Request(seed=-1 if seed is None else int(seed), tool=self.tool,
                                           terrain=self.terrain)
        future = self._reset_client.call_async(request)
        deadline = time.monotonic() + self.timeout
        # no answers meanwhile: the reset does not need them, and the new episode's first state must
        # not be mistaken for an old one
        while not future.done():
            if time.monotonic() > deadline:
                raise GraphTimeout("reset_episode did not answer")
            time.sleep(0.01)
        response = future.result()
        if not response.success:
            raise ValueError(f"reset refused: {response.message}")
        self.infos[0] = {"episode_id": response.episode_id, "seed": response.seed}
        start_ns = self._stamp_to_ns(response.start_time)
        while True:  # the new episode's first observation; anything older is answered with a hold
            obs = self._next_observation()
            if obs.stamp_ns == start_ns:
                break
            if obs.stamp_ns > start_ns:
                raise GraphTimeout(f"missed the first state of episode {response.episode_id}")
            self._agent.actions.put(np.zeros(self.action_dim))
        self._held_first, self._needs_reset = None, False
        return self._emit(obs, {}, first=True, last=False)

    def step(self, actions: np.ndarray) -> dict:
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        if actions.shape[1] != self.action_dim:
            raise ValueError(f"actions have {self.action_dim} values, got {actions.shape[1]}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("non-finite action")
        if self._needs_reset:  # after is_last: the new episode's first observation
            obs = self._held_first or self._next_observation()
            while (episode := self._starts_episode(obs)) is None:  # a late observation of the old episode
                self._agent.actions.put(np.zeros(self.action_dim))
                obs = self._next_observation()
            self._held_first, self._needs_reset = None, False
            self.infos[0] = dict(episode)
            return self._emit(obs, {}, first=True, last=False)
        previous = self._current
        end_ns = previous.stamp_ns + self.period_ns
        action = np.clip(actions[0], -1.0, 1.0)
        penalty = self._action_rate(0, action)  # of the command the policy node sends (msg.action)
        self._answer(action)
        deadline = time.monotonic() + self.timeout
        while True:
            with self._lock:
                if end_ns in self._done and end_ns in self._terms:
                    metrics = self._done.pop(end_ns)
                    self.infos[0] = dict(self.infos[0], **metrics)
                    self._needs_reset = True
                    return self._emit(previous, with_action_rate(self._terms.pop(end_ns), penalty),
                                      first=False, last=True, keep=False)
            try:
                obs = self._agent.observations.get(timeout=0.02)
            except queue.Empty:
                obs = None
            if obs is not None and obs.stamp_ns < end_ns:  # late, of an earlier tick: hold
                self._agent.actions.put(np.zeros(self.action_dim))
            elif obs is not None and obs.stamp_ns > end_ns:
                self._held_first = obs  # the next episode began; its predecessor's end is on its way
            elif obs is not None:
                with self._lock:
                    if not self._lock.wait_for(lambda: obs.stamp_ns in self._terms, timeout=self.timeout):
                        raise GraphTimeout(f"no reward_terms for t={obs.stamp_ns * 1e-9:.3f} s")
                    terms = with_action_rate(self._terms.pop(obs.stamp_ns), penalty)
                    for old in [k for k in self._terms if k < obs.stamp_ns]:
                        del self._terms[old]
                return self._emit(obs, terms, first=False, last=False)
            if time.monotonic() > deadline:
                raise GraphTimeout(f"no observation or episode end within {self.timeout} s")

    def _emit(self, obs, terms: dict, first: bool, last: bool, keep: bool = True) -> dict:
        """terms: the step's reward terms, all of them (REWARD_TERMS order, summed to the reward);
        {} for an episode's first observation (reward 0)."""
        if keep:
            self._current = obs
        if first:
            self._action_rate.reset(0)
        reward = sum(terms.values()) if terms else 0.0
        out = {"proprio": obs.proprio()[None].astype(np.float32), "reward": np.array([reward], np.float32),
               "is_first": np.array([first]), "is_last": np.array([last]), "is_terminal": np.array([False])}
        for name in REWARD_TERMS:
            out[f"log/{name}"] = np.array([terms.get(name, 0.0)], np.float32)
        for key, image in (obs.depth or {}).items():
            out[key] = image[None]
        return out

    def close(self) -> None:
        import rclpy
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        # Executor.shutdown neither waits for callbacks in flight on its thread pool nor stops them
        # touching its guard condition: stop taking new work, let what runs finish, then shut down.
        self._spinning.clear()
        self._agent.closed.set()  # a callback waiting for an action returns (a hold)
        self._spin.join(timeout=2.0)
        self._agent.idle.wait(timeout=2.0)
        time.sleep(0.1)
        self._executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        if self._owns_context:
            rclpy.try_shutdown()
