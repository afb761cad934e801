"""Sequence replay for the recurrent learners:
transitions stored as index histories, optionally prioritised.

A transition (h_t, a_t, R_t, h_{t+1}) of an AOD episode is stored as the environment index,
the views visited v_0..v_{t+1} and the actions a_0..a_t (padded to T_max + 1 / T_max), so the
memory encoder can be re-run over the history at sampling time (features come from the cached
tables; nothing image-sized is stored). Prioritised sampling (Schaul et al.) draws index i with
probability p_i^alpha / sum_j p_j^alpha and returns importance weights (N p_i)^-beta / max;
with a capacity of 20 000 a flat numpy draw is cheaper than a sum tree and exact.

Each row also holds the episode's observed discounted return from its step, G_t (for the mixed
Monte-Carlo target): known at once for a terminal row (G = R_t), written when the episode ends
otherwise (``SlotHistories.returns`` + ``set_returns``), unknown (``ret_known`` False) while it
runs.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class Batch(NamedTuple):
    index: np.ndarray  # int64 [B] buffer slots (for priority updates)
    env: np.ndarray  # int64 [B]
    views: np.ndarray  # int64 [B, T_max + 1] v_0..v_{t+1}, padded with v_{t+1}
    actions: np.ndarray  # int64 [B, T_max] a_0..a_t, padded with -1
    t: np.ndarray  # int64 [B] step of the transition
    reward: np.ndarray  # float32 [B]
    done: np.ndarray  # bool [B] the episode ended with a_t (no bootstrap, no aux target)
    ret: np.ndarray  # float32 [B] observed discounted return from step t (valid where ret_known)
    ret_known: np.ndarray  # bool [B] the episode has ended, so ret is known
    weight: np.ndarray  # float32 [B] importance weights (1 when uniform)


class SequenceReplay:
    def __init__(
        self,
        capacity: int,
        t_max: int,
        prioritized: bool = True,
        alpha: float = 0.6,
        eps: float = 1e-3,
    ):
        self.capacity, self.t_max = int(capacity), int(t_max)
        self.prioritized, self.alpha, self.eps = prioritized, float(alpha), float(eps)
        c = self.capacity
        self.env = np.zeros(c, dtype=np.int64)
        self.views = np.zeros((c, t_max + 1), dtype=np.int64)
        self.actions = np.full((c, t_max), -1, dtype=np.int64)
        self.t = np.zeros(c, dtype=np.int64)
        self.reward = np.zeros(c, dtype=np.float32)
        self.done = np.zeros(c, dtype=bool)
        self.ret = np.zeros(c, dtype=np.float32)
        self.ret_known = np.zeros(c, dtype=bool)
        self.priority = np.zeros(c, dtype=np.float64)
        self.size = 0
        self.cursor = 0
        self.added = 0  # rows ever added: row id n lives in slot n % capacity until overwritten

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        env: np.ndarray,
        views: np.ndarray,
        actions: np.ndarray,
        t: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
    ) -> np.ndarray:
        """Add k transitions (arrays with leading [k]); new ones get the current max priority.
        Returns their row ids (for ``set_returns``)."""
        k = int(np.asarray(env).shape[0])
        ids = self.added + np.arange(k, dtype=np.int64)
        slots = ids % self.capacity
        top = self.priority[: self.size].max() if self.size else 1.0
        self.env[slots], self.views[slots], self.actions[slots] = env, views, actions
        self.t[slots], self.reward[slots], self.done[slots] = t, reward, done
        self.ret[slots], self.ret_known[slots] = reward, done
        self.priority[slots] = top
        self.cursor = int((self.cursor + k) % self.capacity)
        self.size = int(min(self.capacity, self.size + k))
        self.added += k
        return ids

    def set_returns(self, ids: np.ndarray, returns: np.ndarray) -> None:
        """Write the observed returns of rows ``ids``; rows overwritten since are left alone."""
        ids, returns = np.asarray(ids, dtype=np.int64), np.asarray(returns, dtype=np.float32)
        alive = (ids >= 0) & (ids >= self.added - self.capacity)
        slots = ids[alive] % self.capacity
        self.ret[slots], self.ret_known[slots] = returns[alive], True

    def sample(self, batch_size: int, rng: np.random.Generator, beta: float = 1.0) -> Batch:
        n = self.size
        if n == 0:
            raise ValueError('replay is empty')
        if self.prioritized:
            p = self.priority[:n] ** self.alpha
            p /= p.sum()
            index = rng.choice(n, size=batch_size, p=p)
            w = (n * p[index]) ** (-beta)
            weight = (w / w.max()).astype(np.float32)
        else:
            index = rng.integers(0, n, size=batch_size)
            weight = np.ones(batch_size, dtype=np.float32)
        return Batch(
            index=index,
            env=self.env[index],
            views=self.views[index],
            actions=self.actions[index],
            t=self.t[index],
            reward=self.reward[index],
            done=self.done[index],
            ret=self.ret[index],
            ret_known=self.ret_known[index],
            weight=weight,
        )

    def update_priorities(self, index: np.ndarray, td_error: np.ndarray) -> None:
        if self.prioritized:
            self.priority[index] = np.abs(td_error) + self.eps

    def state_dict(self) -> dict[str, np.ndarray | int]:
        return {
            'env': self.env,
            'views': self.views,
            'actions': self.actions,
            't': self.t,
            'reward': self.reward,
            'done': self.done,
            'ret': self.ret,
            'ret_known': self.ret_known,
            'priority': self.priority,
            'size': self.size,
            'cursor': self.cursor,
            'added': self.added,
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ('env', 'views', 'actions', 't', 'reward', 'done', 'priority'):
            getattr(self, name)[...] = np.asarray(state[name])
        self.size, self.cursor = int(state['size']), int(state['cursor'])
        # checkpoints from before the returns were kept: terminal rows only, ids from the cursor
        self.ret[...] = np.asarray(state.get('ret', self.reward))
        self.ret_known[...] = np.asarray(state.get('ret_known', self.done))
        full = self.size >= self.capacity
        self.added = int(state.get('added', self.cursor + (self.capacity if full else 0)))


class SlotHistories:
    """The views and actions of the episodes running in each slot of a vector env.

    ``record`` logs one decision of every slot and returns the replay rows of (h_t, a_t, h_{t+1})
    (views padded with v_{t+1}); ``note`` keeps the replay ids and rewards of those rows, so that
    ``returns`` can give each row its observed discounted return when the episode ends;
    ``restart`` clears the slots whose episode ended.
    """

    def __init__(self, num_slots: int, t_max: int, start_views: np.ndarray):
        self.t_max = int(t_max)
        self.views = np.zeros((num_slots, t_max + 1), dtype=np.int64)
        self.views[:, 0] = start_views
        self.actions = np.full((num_slots, t_max), -1, dtype=np.int64)
        self.row_ids = np.full((num_slots, t_max), -1, dtype=np.int64)
        self.rewards = np.zeros((num_slots, t_max), dtype=np.float32)
        self._rows = np.arange(num_slots)

    def record(
        self, t: np.ndarray, actions: np.ndarray, landed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        self.actions[self._rows, t] = actions
        self.views[self._rows, t + 1] = landed
        pad = np.arange(self.t_max + 1)[None, :] > (t + 1)[:, None]
        return np.where(pad, landed[:, None], self.views), self.actions.copy()

    def note(self, t: np.ndarray, row_ids: np.ndarray, reward: np.ndarray) -> None:
        self.row_ids[self._rows, t], self.rewards[self._rows, t] = row_ids, reward

    def returns(
        self, slots: np.ndarray, t_end: np.ndarray, gamma: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(replay ids, G_t) of every step of the episodes ending in ``slots`` at step ``t_end``:
        G_t = R_t + gamma R_{t+1} + ... + gamma^(t_end - t) R_t_end."""
        taken = np.arange(self.t_max)[None, :] <= np.asarray(t_end)[:, None]  # [k, T_max]
        rewards = np.where(taken, self.rewards[slots], 0.0)  # steps after the end earn nothing
        returns = np.zeros(rewards.shape, dtype=np.float64)
        g = np.zeros(rewards.shape[0])
        for step in range(self.t_max - 1, -1, -1):  # backwards: G_t = R_t + gamma G_{t+1}
            g = rewards[:, step] + gamma * g
            returns[:, step] = g
        return self.row_ids[slots][taken], returns[taken].astype(np.float32)

    def restart(self, slots: np.ndarray, start_views: np.ndarray) -> None:
        self.actions[slots] = -1
        self.row_ids[slots] = -1
        self.views[slots, 0] = start_views


def fill_with_random_episodes(
    replay: SequenceReplay, tables, transitions: int, seed: int = 0, num_slots: int = 64
) -> SequenceReplay:
    """Add ``transitions`` transitions of uniformly random episodes (tests and benchmarks)."""
    from ludo_sim.aod.core import EnvConfig
    from ludo_sim.aod.observation import ObservationConfig
    from ludo_sim.aod.vector_env import VectorAODEnv

    rng = np.random.default_rng(seed)
    venv = VectorAODEnv(
        tables,
        num_slots,
        EnvConfig(t_max=replay.t_max),
        ObservationConfig(mode='geometry'),
        seed=seed,
    )
    venv.reset()
    slots = SlotHistories(num_slots, replay.t_max, venv.view)
    while len(replay) < transitions:
        actions = rng.integers(0, venv.dynamics.num_actions, size=num_slots)
        t, env = venv.t.copy(), venv.env.copy()
        _, reward, done, _, info = venv.step(actions, observe=False)
        views, acts = slots.record(t, actions, info['final_view'])
        replay.add(env, views, acts, t, reward, done)
        slots.restart(np.flatnonzero(done), info['view'][done])
    return replay


def table_histories(dynamics: Any, n: int, t_max: int, rng: np.random.Generator) -> Batch:
    """``n`` histories drawn from the tables rather than from acting (``table_ratio``): a
    uniform start (environment, then view, as the environment starts episodes), then
    t ~ U{0..T_max-1} random in-region moves. Only h_t matters to the full backup, which
    regresses every action there: ``views`` is padded with v_t, ``reward``/``done``/``ret`` are
    unused (zero) and ``index`` is -1 (no replay slot to re-prioritise)."""
    u = rng.random((2, n))
    env, view = dynamics.sample_start(u[0], u[1])
    env, view = np.asarray(env, np.int64), np.asarray(view, np.int64)
    t = rng.integers(0, t_max, size=n)
    views = np.repeat(view[:, None], t_max + 1, axis=1)
    actions = np.full((n, t_max), -1, dtype=np.int64)
    moves = np.flatnonzero(~dynamics.action_is_stop)
    rows = np.arange(n)
    for step in range(t_max - 1):
        active = step < t
        if not active.any():
            break
        dest = dynamics.next_view[views[:, step]][:, moves]  # [n, M]
        can = dynamics.valid_action_mask(env, views[:, step])[:, moves]
        pick = np.where(can, rng.random(can.shape), -1.0).argmax(1)
        ok = can[rows, pick]
        t[active & ~ok] = step  # no in-region move from here: the history ends at v_step
        go = active & ok
        actions[go, step] = moves[pick[go]]
        views[go, step + 1 :] = dest[rows, pick][go][:, None]
    zeros = np.zeros(n, dtype=np.float32)
    return Batch(
        index=np.full(n, -1, dtype=np.int64),
        env=env,
        views=views,
        actions=actions,
        t=t.astype(np.int64),
        reward=zeros,
        done=np.zeros(n, dtype=bool),
        ret=zeros,
        ret_known=np.zeros(n, dtype=bool),
        weight=np.ones(n, dtype=np.float32),
    )


def concat_batches(a: Batch, b: Batch) -> Batch:
    """One batch of ``a``'s rows then ``b``'s."""
    return Batch(*(np.concatenate([x, y]) for x, y in zip(a, b)))
