"""Policy-guided search: a trained policy proposes, its critic ranks, a sampling planner backs it up.

``sac-search``, ``ppo-search`` and ``ddpg-search`` plan with a tree of needle states grown from
the policy's own rollouts (in the spirit of MPNet's neural planner with a classical fallback,
and of AlphaZero's policy-as-proposal / critic-as-heuristic search):

1. **Proposals**: from every start, ``samples`` rollouts in one batch, the deterministic one
   and ``samples - 1`` drawn from the policy at ``temperature`` -- exactly the rollouts of the
   ``<algo>-sampled`` planner with the same seed, so the search is never worse than it. Every
   state they visit before their end becomes a node of the problem's tree.
2. **Branching** (backtracking): while a problem is unsolved, each round picks
   ``branch_nodes`` of its open nodes -- the best by the critic's value ``V(s)`` (SAC/DDPG:
   ``Q(s, pi(s))``, the smaller twin; PPO: its value network), less ``expansion_penalty``
   per earlier expansion, and one at random -- tries ``branch_rolls`` stratified actions
   (other rolls) at each, keeps the ``branch_dives`` the critic's ``Q(s, a)`` ranks best
   (PPO: a random subset) and continues each with the deterministic policy. A rollout that
   hits an obstacle or leaves the volume adds its states up to the last safe one; a node
   whose every branch fails its first step is a dead end and is closed; a node is expanded at
   most ``max_expansions`` times. All problems' nodes are scored, and all their branches
   rolled out, in one batch per round.
3. **Fallback**: when a problem's proposals are exhausted (no open node left) or its policy
   phase has used ``policy_fraction`` of the time limit, the batched RRT ``fastrrt``
   (:mod:`needlesim.planners.sampling`) searches with its own full ``time_limit``
   (``fallback_time="own"``, the default: the policy phase comes on top, so a problem costs
   at most ``(1 + policy_fraction) * time_limit`` and the search solves what fastrrt with
   the same limit and seed solves, whatever the load) or the rest of the time limit
   (``"shared"``), so the search is complete in fastrrt's sense. ``fallback="group"`` runs it only for a
   ``(scene, starts, target)`` group none of whose starts is solved (the entry search needs
   one good entry, not every one); ``"none"`` never.

Every rollout step passes the batched environment's collision test (grid bound, exact swept
check where the grid cannot clear it); the chosen plan is re-validated from scratch
(:func:`needlesim.planners.base.finish_plan`), and of several reached candidates the one with
the largest grid clearance that the validator accepts is returned. ``plan.info
["min_clearance_mm"]`` is :func:`needlesim.distance.path_clearance` of the plan's dense
points (what the benchmark measures), never an estimate.

**Anytime**: with ``anytime=True`` a solved problem keeps branching (and collecting reached
leaves) until the time limit; the clearest valid one is returned.

**Time**: a round's wall time is shared among the problems it advanced, in proportion to
their rollouts; ``computation_time`` is a problem's share of the proposal and branching
rounds plus its own fallback search, ``info["first_solution_time"]`` the share at the end of
the round that first reached the target. Set-up (model, grids, FCL trees, the solvability
oracle's screening) and the final validation are not timed, as for every planner.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from needlesim.distance import path_clearance
from needlesim.kinematics import Pose
from needlesim.plan import Plan
from needlesim.planners.base import finish_plan
from needlesim.planners.critic import NumpyCritic
from needlesim.planners.policy import PolicyConfig, PolicyPlanner
from needlesim.planners.rollout import record_plan, rollout, rollout_path
from needlesim.planners.sampling import SamplingConfig, _Search, kernel_context
from needlesim.env.clearance import GridClearance

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = ["FALLBACK_TIMES", "SEARCH_FALLBACKS", "SearchConfig", "PolicySearchPlanner"]

SEARCH_FALLBACKS = ("each", "group", "none")
"""When the sampling fallback runs: for every unsolved start, only for a group with none
solved, never."""

FALLBACK_TIMES = ("own", "shared")
"""The fallback's time: the full ``time_limit`` on top of the policy phase, or what the policy
phase left of it."""

_REACHED, _DEPTH = 1, 4  # rollout termination codes (needlesim.env.vector.TERMINATION_CODES)


@dataclass(frozen=True)
class SearchConfig(PolicyConfig):
    """Settings of the policy-guided search (the :class:`PolicyConfig` fields, and these).

    Attributes:
        time_limit: wall-clock limit per problem, s (> 0, finite).
        samples: proposal rollouts per start (the deterministic one and ``samples - 1`` drawn).
        branch_nodes: nodes expanded per unsolved problem and round.
        branch_rolls: actions tried at each expanded node (stratified over the action box).
        branch_dives: of those, how many are continued with the policy (the critic's best).
        max_expansions: times a node may be expanded.
        expansion_penalty: subtracted from a node's standardised value per earlier expansion.
        max_rounds: branching rounds per problem at most.
        policy_fraction: share of ``time_limit`` the proposal and branching rounds may use
            before the fallback takes over (1: the fallback only runs once no node is open).
        fallback: ``"each"``, ``"group"`` or ``"none"`` (:data:`SEARCH_FALLBACKS`; module docstring).
        fallback_time: ``"own"`` (the fallback gets the full ``time_limit``, the policy phase
            on top) or ``"shared"`` (what the policy phase left of it) (:data:`FALLBACK_TIMES`).
        fallback_tree: start the fallback's tree with the policy's nodes (True) or from the
            start alone with fastrrt's own seed (False: the fallback then repeats fastrrt's
            very search, so the search solves what fastrrt solves in the time left).
        anytime: keep branching after the first solution until the time limit.
        deterministic_first: roll and validate the deterministic proposals before the sampled
            ones (a problem the deterministic rollout solves has a first solution after one
            needle's rollout; a plan it then loses to a clearer sampled one cost a validation,
            which is timed). False: all proposals in one batch. The returned plans are the same.
    """

    time_limit: float = 1.0
    samples: int = 16
    branch_nodes: int = 4
    branch_rolls: int = 8
    branch_dives: int = 3
    max_expansions: int = 2
    expansion_penalty: float = 1.0
    max_rounds: int = 16
    policy_fraction: float = 0.2
    fallback: str = "each"
    fallback_time: str = "own"
    fallback_tree: bool = False
    anytime: bool = False
    deterministic_first: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        limit = self.time_limit
        if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not math.isfinite(limit) or limit <= 0:
            raise ValueError(f"SearchConfig.time_limit must be a finite number of seconds > 0, got {limit!r}")
        for name in ("branch_nodes", "branch_rolls", "branch_dives", "max_expansions", "max_rounds"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"SearchConfig.{name} must be an int >= 1, got {value!r}")
        if self.branch_dives > self.branch_rolls:
            raise ValueError(f"SearchConfig.branch_dives ({self.branch_dives}) must be <= branch_rolls "
                             f"({self.branch_rolls})")
        if not (isinstance(self.expansion_penalty, (int, float)) and math.isfinite(self.expansion_penalty)
                and self.expansion_penalty >= 0):
            raise ValueError(f"SearchConfig.expansion_penalty must be a finite number >= 0, got {self.expansion_penalty!r}")
        if not (isinstance(self.policy_fraction, (int, float)) and 0 < self.policy_fraction <= 1):
            raise ValueError(f"SearchConfig.policy_fraction must be in (0, 1], got {self.policy_fraction!r}")
        for name in ("fallback_tree", "anytime", "deterministic_first"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SearchConfig.{name} must be True or False, got {getattr(self, name)!r}")
        if self.fallback not in SEARCH_FALLBACKS:
            raise ValueError(f"SearchConfig.fallback must be one of {SEARCH_FALLBACKS}, got {self.fallback!r}")
        if self.fallback_time not in FALLBACK_TIMES:
            raise ValueError(f"SearchConfig.fallback_time must be one of {FALLBACK_TIMES}, got {self.fallback_time!r}")


class _Nodes:
    """Growable arrays of the search's nodes (every problem's tree in one set of arrays)."""

    _FIELDS = {"job": (np.int64, ()), "parent": (np.int64, ()), "position": (np.float64, (3,)),
               "quaternion": (np.float64, (4,)), "bevel": (np.float64, ()), "steps": (np.int64, ()),
               "last_action": (np.float64, ()), "roll": (np.float64, ()), "clearance": (np.float64, ()),
               "value": (np.float64, ()), "expansions": (np.int64, ()), "open": (bool, ())}

    def __init__(self, capacity: int = 4096) -> None:
        self.size = 0
        for name, (dtype, shape) in self._FIELDS.items():
            setattr(self, name, np.zeros((capacity,) + shape, dtype=dtype))

    def add(self, **columns: np.ndarray) -> np.ndarray:
        """Append nodes (every field of :attr:`_FIELDS`); returns their indices."""
        count = len(columns["job"])
        capacity = self.job.shape[0]
        if self.size + count > capacity:
            new = max(self.size + count, 2 * capacity)
            for name in self._FIELDS:
                old = getattr(self, name)
                array = np.zeros((new,) + old.shape[1:], dtype=old.dtype)
                array[: self.size] = old[: self.size]
                setattr(self, name, array)
        rows = np.arange(self.size, self.size + count)
        for name in self._FIELDS:
            getattr(self, name)[rows] = columns[name]
        self.size += count
        return rows

    def path(self, node: int) -> list[int]:
        """Node indices from the root to ``node``."""
        nodes = [int(node)]
        while self.parent[nodes[-1]] >= 0:
            nodes.append(int(self.parent[nodes[-1]]))
        return nodes[::-1]

    def state(self, nodes: np.ndarray, roots: np.ndarray, step_length: float) -> dict[str, np.ndarray]:
        """The batched environment's mid-episode state of ``nodes`` (``NeedleBatch.place``),
        their episodes started at ``roots`` (node indices, one per node)."""
        return {"quaternion": self.quaternion[nodes], "bevel": self.bevel[nodes],
                "depth": self.steps[nodes] * step_length, "last_action": self.last_action[nodes],
                "start_position": self.position[roots], "start_quaternion": self.quaternion[roots]}


class PolicySearchPlanner(PolicyPlanner):
    """``<algo>-search``: the policy-guided search of the module docstring.

    ``plan``, ``plan_many`` and ``plan_problems`` as :class:`PolicyPlanner` (the screening of
    starts the needle cannot take, the oracle, the per-scene set-up); every problem is searched
    in the same batched rounds. Needs a flat-observation (non-HER) model.
    """

    def __init__(self, algo: str, config: SearchConfig | None = None, name: str | None = None) -> None:
        config = config if config is not None else SearchConfig()
        if not isinstance(config, SearchConfig):
            raise ValueError(f"config must be a SearchConfig, got {type(config).__name__}")
        super().__init__(algo, config, name=name if name is not None else f"{algo}-search")
        if self.her:
            raise ValueError(f"{self.name}: the search needs a flat-observation model; {self.model_path} is a HER "
                             "(goal-conditioned) model")
        self._critic: NumpyCritic | None = None

    def plan(self, scene: "Scene", start: Any, target: Any = None) -> Plan:
        """Search from ``start`` (a position; the episode starts in the insertion frame) to
        ``target`` (default: the scene's target)."""
        return self.plan_problems([(scene, [start], target)])[0][0]

    def _roll_jobs(self, jobs: list[tuple[int, int, np.ndarray, int]], contexts: list[Any],
                   centres: list[np.ndarray], results: list[list[Plan | None]]) -> None:
        """Search every job (problem, slot, start, context) and put its plan in ``results``."""
        if self._critic is None:
            self._critic = NumpyCritic(self._model, self._actor)
        search = _BatchSearch(self, jobs, contexts, centres)
        search.run()
        for index, (p, slot, _, _) in enumerate(jobs):
            results[p][slot] = search.result(index)


class _BatchSearch:
    """The rounds of one batched search over several jobs (module docstring)."""

    def __init__(self, planner: PolicySearchPlanner, jobs: list[tuple[int, int, np.ndarray, int]],
                 contexts: list[Any], centres: list[np.ndarray]) -> None:
        self.planner, self.config, self.env_config = planner, planner.config, planner.env_config
        self.contexts, self.centres = contexts, centres
        self.bank = planner._bank(contexts)
        self.rollout_path = rollout_path(planner.env_config, planner._actor, contexts)
        self.grids = planner._grids(contexts, self.rollout_path)  # the compiled rollout's tables (set-up), or None
        self.critic: NumpyCritic = planner._critic  # type: ignore[assignment]
        self.actor = planner._actor
        self.jobs = jobs
        n = len(jobs)
        self.group = np.array([job[0] for job in jobs], dtype=np.int64)
        self.context_of = np.array([job[3] for job in jobs], dtype=np.int64)
        self.rng = np.random.default_rng(self.config.seed)
        self.nodes = _Nodes()
        self.spent = np.zeros(n)              # s of search charged to each job
        self.first_solution = np.full(n, math.nan)
        self.rounds = np.zeros(n, dtype=np.int64)
        # Per job: rollouts (start node, record) not yet added to the tree, and those that
        # reached the target but are not yet validated.
        self.pending: list[list[tuple[int, dict[str, Any]]]] = [[] for _ in range(n)]
        self.reached: list[list[tuple[int, dict[str, Any]]]] = [[] for _ in range(n)]
        self.best: list[Plan | None] = [None] * n  # the validated solution of each job
        self.best_clearance = np.full(n, -np.inf)
        self.validation_s = np.zeros(n)  # s the validation of each job's best took (untimed)
        self.solved_at = np.full(n, math.nan)  # the job's spent time when its best was found
        self.leaves = np.zeros(n, dtype=np.int64)
        self.rejected = np.zeros(n, dtype=np.int64)
        self.proposals: list[dict[str, Any]] = []  # each job's deterministic rollout record
        self.fallback: list[Plan | None] = [None] * n
        self.counts = {"rollouts": 0, "branched_nodes": 0, "dead_ends": 0}
        poses = np.stack([np.asarray(j[2], dtype=np.float64) for j in jobs])  # (J, 7) start poses
        roots = self.nodes.add(job=np.arange(n), parent=np.full(n, -1), position=poses[:, :3],
                               quaternion=poses[:, 3:], bevel=np.zeros(n),
                               steps=np.zeros(n, dtype=np.int64), last_action=np.zeros(n), roll=np.zeros(n),
                               clearance=np.full(n, np.inf), value=np.full(n, np.nan),
                               expansions=np.zeros(n, dtype=np.int64), open=np.ones(n, dtype=bool))
        self.roots = roots

    # ------------------------------------------------------------------ rollouts -> nodes
    def _dive(self, starts: np.ndarray, first_actions: np.ndarray | None, explore: np.ndarray | None
              ) -> list[dict[str, Any]]:
        """Roll the policy out from nodes ``starts`` (one batch), add the visited states as
        nodes, record goal leaves and charge the wall time to the jobs; returns the records."""
        nodes, config = self.nodes, self.env_config
        records, elapsed = rollout(self.contexts, self.context_of[nodes.job[starts]], nodes.position[starts], config,
                                   self.actor, self.bank, explore=explore, rng=self.rng,
                                   state=self._state(starts), first_actions=first_actions, grids=self.grids)
        began = time.perf_counter()
        self.counts["rollouts"] += len(records)
        for start, record in zip(starts, records):
            job = int(nodes.job[start])
            self.pending[job].append((int(start), record))
            if record["termination"] == _REACHED:
                self.reached[job].append((int(start), record))
                self.leaves[job] += 1
        self._charge(nodes.job[starts], elapsed + time.perf_counter() - began)
        return records

    def _materialise(self, active: np.ndarray) -> None:
        """Turn the pending rollouts of the ``active`` jobs into tree nodes (jobs solved by
        their first proposals never pay for this)."""
        began = time.perf_counter()
        jobs = np.nonzero(active)[0]
        for job in jobs:
            for start, record in self.pending[job]:
                self._add_record(start, record)
            self.pending[job] = []
        self._charge(jobs, time.perf_counter() - began)

    def _state(self, node_ids: np.ndarray) -> dict[str, np.ndarray]:
        return self.nodes.state(node_ids, self.roots[self.nodes.job[node_ids]], self.env_config.step_length)

    def _add_record(self, start: int, record: dict[str, Any]) -> None:
        """The states of one rollout from node ``start`` as a chain of nodes (up to the last
        safe one when it ended in an obstacle or out of the volume; a goal leaf is closed)."""
        nodes, config = self.nodes, self.env_config
        termination = record["termination"]
        count = len(record["rolls"]) if termination in (_REACHED, _DEPTH, 0) else len(record["rolls"]) - 1
        if count <= 0:
            return
        job = int(nodes.job[start])
        steps = nodes.steps[start] + np.arange(1, count + 1)
        clearance = np.minimum.accumulate(np.minimum(record["clearances"][:count], nodes.clearance[start]))
        distance = np.linalg.norm(record["poses"][1:count + 1, :3] - self.centres[self.group[job]], axis=1)
        hopeless = steps * config.step_length + distance - config.target_radius > config.max_insertion + 1e-9
        is_open = ~hopeless & (steps < config.max_steps)
        if termination == _REACHED:
            is_open[-1] = False
        nodes.add(job=np.full(count, job), parent=np.concatenate([[start], np.arange(count - 1) + nodes.size]),
                          position=record["poses"][1:count + 1, :3], quaternion=record["poses"][1:count + 1, 3:],
                          bevel=record["bevels"][:count], steps=steps, last_action=record["actions"][:count],
                          roll=record["rolls"][:count], clearance=clearance, value=np.full(count, np.nan),
                          expansions=np.zeros(count, dtype=np.int64), open=is_open)

    def _charge(self, jobs: np.ndarray, seconds: float) -> None:
        """Share ``seconds`` among ``jobs`` (one entry per rollout, so in proportion to them)."""
        counts = np.bincount(jobs, minlength=len(self.jobs))
        self.spent += seconds * counts / max(int(counts.sum()), 1)

    # ------------------------------------------------------------------ the rounds
    def run(self) -> None:
        """Proposals, branching rounds, then the fallback (module docstring)."""
        config = self.config
        k = config.samples
        n = len(self.jobs)
        # The proposal round in two batches: the deterministic rollouts first (an easy
        # problem's first solution costs one needle's rollout), then the sampled ones (no
        # random draw is spent on the deterministic ones, so they are the draws of one batch).
        if config.deterministic_first:
            self.proposals = self._dive(self.roots, None, None)
            self._mark_solved()
            if k > 1:
                self._dive(np.repeat(self.roots, k - 1), None, np.ones(n * (k - 1), dtype=bool))
        else:
            self.proposals = self._dive(np.repeat(self.roots, k), None, np.tile(np.arange(k) > 0, n))[::k]
        self._mark_solved()
        solved = self._solved()
        self.solved_at[solved] = self.spent[solved]  # a plan is returned after the whole round
        while True:
            active = self._active()
            if not active.any():
                break
            self._branch(active)
            self.rounds[active] += 1
            self._mark_solved()
        self._fall_back()

    def _mark_solved(self) -> None:
        """Validate the new goal leaves of each job, clearest first, until one that beats the
        job's best passes (the environment ends an episode when the tip enters the sphere,
        even if the rest of that step touches an obstacle: the validator does not accept
        such a plan). A rejected candidate's validation is search time and charged to its
        job; the accepted one's is not (as no planner's final validation is)."""
        env = self.env_config
        for job, leaves in enumerate(self.reached):
            if not leaves:
                continue
            self.reached[job] = []
            scene = self.contexts[self.context_of[job]].scene
            centre = self.centres[self.group[job]]
            clearances = [min(float(self.nodes.clearance[start]), record["min_clearance"]) for start, record in leaves]
            for index in np.argsort(-np.asarray(clearances), kind="stable"):
                if clearances[index] <= self.best_clearance[job]:
                    break
                began = time.perf_counter()
                candidate = self._candidate(*leaves[index])
                plan = finish_plan(scene, record_plan(candidate, centre, env, self.planner.name, 0.0, {}),
                                   needle_radius=env.needle_radius, max_insertion=env.max_insertion)
                if plan.reached_target:
                    # the plan it replaces was validated for nothing: search time
                    self.spent[job] += self.validation_s[job]
                    self.validation_s[job] = time.perf_counter() - began
                    self.best[job], self.best_clearance[job] = plan, clearances[index]
                    self.solved_at[job] = self.spent[job]
                    if math.isnan(self.first_solution[job]):
                        self.first_solution[job] = self.spent[job]
                    break
                self.rejected[job] += 1
                self.spent[job] += time.perf_counter() - began

    def _solved(self) -> np.ndarray:
        return np.array([plan is not None for plan in self.best], dtype=bool)

    def _solved_groups(self) -> set[int]:
        return {int(g) for g in self.group[self._solved()]}

    def _active(self) -> np.ndarray:
        """(J,) bool: jobs that take part in the next branching round."""
        config = self.config
        solved = self._solved()
        budget = np.where(solved, config.time_limit, config.policy_fraction * config.time_limit)
        active = (self.spent < budget) & (self.rounds < config.max_rounds)
        if not config.anytime:
            active &= ~solved
            if config.fallback == "group":
                active &= ~np.isin(self.group, list(self._solved_groups()))
        self._materialise(active)
        size = self.nodes.size
        has_open = np.bincount(self.nodes.job[:size][self._selectable()], minlength=len(self.jobs)) > 0
        return active & has_open

    def _selectable(self) -> np.ndarray:
        nodes = self.nodes
        size = nodes.size
        return nodes.open[:size] & (nodes.expansions[:size] < self.config.max_expansions)

    def _observe(self, node_ids: np.ndarray) -> np.ndarray:
        """(M, D) observations of nodes ``node_ids`` (the environment's, in one batch)."""
        # lazy: the batched environment loads FCL and trimesh; only needed once a search runs
        from needlesim.env.vector import NeedleBatch

        nodes, config = self.nodes, self.env_config
        batch = NeedleBatch(self.contexts, config, len(node_ids), exact_fractions=False, bank=self.bank)
        batch.place(np.arange(len(node_ids)), self.context_of[nodes.job[node_ids]], nodes.position[node_ids],
                    state=self._state(node_ids))
        return batch.observe()

    def _select(self, active: np.ndarray) -> np.ndarray:
        """The nodes to expand this round: per active job the ``branch_nodes - 1`` best by
        standardised critic value less the expansion penalty, and one more at random."""
        config, nodes = self.config, self.nodes
        size = nodes.size
        candidates = np.nonzero(self._selectable() & active[nodes.job[:size]])[0]
        unscored = candidates[np.isnan(nodes.value[candidates])]
        if unscored.size:
            nodes.value[unscored] = self.critic.value(self._observe(unscored))
        chosen = []
        jobs = nodes.job[candidates]
        order = np.argsort(jobs, kind="stable")
        candidates, jobs = candidates[order], jobs[order]
        splits = np.flatnonzero(np.diff(jobs)) + 1
        for group in np.split(candidates, splits):
            values = nodes.value[group]
            spread = float(values.std()) or 1.0
            score = (values - values.mean()) / spread - config.expansion_penalty * nodes.expansions[group]
            best = group[np.argsort(-score, kind="stable")[: max(config.branch_nodes - 1, 1)]]
            rest = np.setdiff1d(group, best)
            if config.branch_nodes > 1 and rest.size:
                best = np.append(best, self.rng.choice(rest))
            chosen.append(best)
        return np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)

    def _branch(self, active: np.ndarray) -> None:
        """One round: expand the selected nodes with other rolls, continue the best with the policy."""
        config, nodes = self.config, self.nodes
        began = time.perf_counter()
        chosen = self._select(active)
        if chosen.size == 0:
            return
        nodes.expansions[chosen] += 1
        self.counts["branched_nodes"] += int(chosen.size)
        r, d = config.branch_rolls, config.branch_dives
        offsets = self.rng.random((chosen.size, 1))
        actions = -1.0 + 2.0 * (np.arange(r)[None, :] + offsets) / r  # stratified over the action box
        if self.critic.has_q:
            observations = np.repeat(self._observe(chosen), r, axis=0)
            q = self.critic.q(observations, actions.reshape(-1, 1)).reshape(chosen.size, r)
            picks = np.argsort(-q, axis=1)[:, :d]
        else:
            picks = np.argsort(self.rng.random((chosen.size, r)), axis=1)[:, :d]
        first = np.take_along_axis(actions, picks, axis=1).reshape(-1, 1)
        starts = np.repeat(chosen, d)
        self._charge(nodes.job[starts], time.perf_counter() - began)
        records = self._dive(starts, first, None)
        failed_first = np.array([r["termination"] not in (0, _REACHED, _DEPTH) and len(r["rolls"]) == 1
                                 for r in records]).reshape(chosen.size, d)
        dead = chosen[failed_first.all(axis=1)]
        nodes.open[dead] = False
        self.counts["dead_ends"] += int(dead.size)

    # ------------------------------------------------------------------ fallback and results
    def _fall_back(self) -> None:
        """fastrrt for each unsolved job: its own ``time_limit`` or the rest of it (``fallback_time``)."""
        config = self.config
        if config.fallback == "none":
            return
        solved_groups = self._solved_groups()
        for job, best in enumerate(self.best):
            if best is not None or (config.fallback == "group" and int(self.group[job]) in solved_groups):
                continue
            remaining = config.time_limit - (self.spent[job] if config.fallback_time == "shared" else 0.0)
            if remaining <= 0:
                continue
            self.fallback[job] = self._sampling_search(job, remaining)

    def _sampling_search(self, job: int, seconds: float) -> Plan | None:
        """fastrrt for job ``job`` within ``seconds`` (from its policy tree with ``fallback_tree``);
        its (unvalidated) plan, or None."""
        env, nodes = self.env_config, self.nodes
        context = self.contexts[self.context_of[job]]
        scene = context.scene
        sampling = SamplingConfig(time_limit=seconds, seed=self.config.seed, step_length=env.step_length,
                                  kappa=env.kappa, max_insertion=env.max_insertion, target_radius=env.target_radius,
                                  needle_radius=env.needle_radius)
        root = int(self.roots[job])
        start = Pose.unchecked(nodes.position[root].copy(), nodes.quaternion[root].copy())
        centre = self.centres[self.group[job]]
        rng = self.rng if self.config.fallback_tree else np.random.default_rng(self.config.seed)
        grid = GridClearance(scene) if scene.obstacles else None
        # fastrrt's compiled kernels and packed grids: set-up (cached), before the search's clock
        search = _Search(scene, sampling, start, centre, rng, grid, anytime=False, compiled=kernel_context(scene, grid))
        if self.config.fallback_tree:
            self._materialise(np.arange(len(self.jobs)) == job)
            self._seed_tree(search, job)
        return self._finish_sampling(search, job)

    def _seed_tree(self, search: _Search, job: int) -> None:
        """Add job ``job``'s policy nodes to the fallback's tree (root -> its node 0)."""
        nodes = self.nodes
        size, root = nodes.size, int(self.roots[job])
        mine = np.nonzero((nodes.job[:size] == job) & (np.arange(size) != root))[0]  # parents come first
        if mine.size == 0:
            return
        index = np.full(size, -1, dtype=np.int64)
        index[root] = 0
        index[mine] = np.arange(1, mine.size + 1)
        search.add_nodes(nodes.position[mine], nodes.quaternion[mine], index[nodes.parent[mine]], nodes.roll[mine],
                         nodes.steps[mine], nodes.clearance[mine])
        search.tree.open[1:mine.size + 1] = nodes.open[mine]

    def _finish_sampling(self, search: _Search, job: int) -> Plan | None:
        """Run the fallback ``search`` of job ``job``; its (unvalidated) plan, or None."""
        node, info = search.run()
        self.spent[job] += info.pop("elapsed")
        for key in ("min_clearance_mm", "history"):  # grid estimates: no claim of clearance
            info.pop(key, None)
        if node is None:
            return None
        return search.plan_of(node, self.planner.name, float(self.spent[job]), {"fallback_search": info})

    def _candidate(self, start: int, record: dict[str, Any]) -> dict[str, Any]:
        """The rollout-style record of the whole path: the tree path to node ``start``, then
        ``record`` (a rollout from it)."""
        nodes = self.nodes
        path = np.array(self.nodes.path(start))
        steps = path[1:]
        prefix = np.concatenate([nodes.position[path[:-1]], nodes.quaternion[path[:-1]]], axis=1)
        return {"poses": np.concatenate([prefix, record["poses"]]),
                "bevels": np.concatenate([nodes.bevel[steps], record["bevels"]]),
                "rolls": np.concatenate([nodes.roll[steps], record["rolls"]]), "termination": record["termination"],
                "min_clearance": min(float(nodes.clearance[start]), record["min_clearance"])}

    def result(self, job: int) -> Plan:
        """The validated plan of job ``job``, with the search's statistics in ``info``."""
        planner, env = self.planner, self.env_config
        scene = self.contexts[self.context_of[job]].scene
        centre = self.centres[self.group[job]]
        size = self.nodes.size
        info = {"model_path": str(planner.model_path), "observation": env.observation,
                "action_mode": env.action_mode, "samples": self.config.samples,
                "temperature": self.config.temperature, "time_limit": self.config.time_limit,
                "anytime": self.config.anytime, "batch_size": len(self.jobs), "rounds": int(self.rounds[job]),
                "tree_nodes": int(np.count_nonzero(self.nodes.job[:size] == job)),
                "reached_leaves": int(self.leaves[job]), "rejected_leaves": int(self.rejected[job]),
                "first_solution_time":
                None if math.isnan(self.first_solution[job]) else float(self.first_solution[job]),
                "fallback_used": False,
                "rollout_path": self.rollout_path, **self.counts}
        if planner.config_note:
            info["note"] = planner.config_note
        fallback = self.fallback[job]
        if fallback is not None:
            info.update(fallback.info, fallback_used=True, first_solution_time=float(self.spent[job]))
            plan = finish_plan(scene, dataclasses.replace(fallback, info=info), needle_radius=env.needle_radius,
                               max_insertion=env.max_insertion)
        elif self.best[job] is not None:
            best = self.best[job]
            seconds = float(self.spent[job] if self.config.anytime else self.solved_at[job])
            plan = dataclasses.replace(best, computation_time=seconds, info={**info, **best.info})
        else:  # the deterministic proposal's failure
            proposal = record_plan(self.proposals[job], centre, env, planner.name, float(self.spent[job]), info)
            plan = finish_plan(scene, proposal, needle_radius=env.needle_radius, max_insertion=env.max_insertion,
                               status=None if proposal.reached_target else proposal.status)
        return _claim_clearance(scene, plan)


def _claim_clearance(scene: "Scene", plan: Plan) -> Plan:
    """``plan`` with ``info["min_clearance_mm"]`` set to :func:`needlesim.distance.path_clearance`
    of its dense points (the benchmark's measure) when it reached the target, else absent."""
    info = dict(plan.info)
    info.pop("min_clearance_mm", None)  # the fallback's grid estimate is no claim
    if plan.reached_target:
        info["min_clearance_mm"] = float(path_clearance(scene, plan.dense_points()).min_distance)
    return dataclasses.replace(plan, info=info)
