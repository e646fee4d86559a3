"""The plan (docs/design.md §5, contract) and the per-agent results of the reference evaluator."""

from __future__ import annotations

from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class PlanStatus(StrEnum):
    """How a solve ended (docs/design.md §4.4); one named enum in the OpenAPI document, values as before."""

    OPTIMAL = "optimal"
    FEASIBLE = "feasible"
    INFEASIBLE = "infeasible"
    UNKNOWN = "unknown"


PLAN_STATUSES_WITH_TRAJECTORIES: frozenset[str] = frozenset({"optimal", "feasible"})
"""The plan statuses that come with trajectories (a plan to show); viewer.js spells the same set."""


def has_plan(status: str | None) -> bool:
    """Whether a plan of this status has trajectories: ``optimal`` or ``feasible``."""
    return status in PLAN_STATUSES_WITH_TRAJECTORIES


class Assist(BaseModel):
    """A CAT instance the plan relies on that held through collaboration rather than through the label."""

    model_config = ConfigDict(frozen=True)
    time: int = Field(ge=0, description="Time step k at which the CAT held through collaboration.")
    cat: str = Field(description="The CAT, printed as formula text.")
    helpers: list[str] = Field(
        description="Ids of the agents in the same node holding the augmenting capability."
    )


class AgentResult(BaseModel):
    """How one agent's trajectory scores under the reference semantics."""

    model_config = ConfigDict(frozen=True)
    id: str = Field(description="The agent's id.")
    satisfied: bool = Field(description="Whether the agent's task holds at time 0.")
    rho: Literal[1, -1] = Field(description="+1 if satisfied, -1 otherwise (the paper's rho).")
    motion_cost: int = Field(ge=0, description="J_j: moves that are not self-transitions.")
    performance: int = Field(description="P_j = M * rho_j - J_j.")
    assists: list[Assist] = Field(
        default_factory=list, description="CAT instances the plan relies on that held through collaboration."
    )


class Witness(BaseModel):
    """A team atom instance a satisfied team task relies on (docs/design.md §10.4): when, where, and who."""

    model_config = ConfigDict(frozen=True)
    time: int = Field(ge=0, description="Time step k at which the atom held.")
    atom: str = Field(description="The atom, printed as formula text, e.g. `count(inspect @ Bridge) >= 1`.")
    node: str = Field(description="The node where it held: the counted node, or the named agent's node.")
    agents: list[str] = Field(description="The agents it counted there (or the one agent it names).")


class TeamTaskResult(BaseModel):
    """How a team task scores under the reference semantics (docs/design.md §10)."""

    model_config = ConfigDict(frozen=True)
    id: str = Field(description="The team task's id.")
    satisfied: bool = Field(description="Whether the team task holds at time 0.")
    rho: Literal[1, -1] = Field(description="+1 if satisfied, -1 otherwise.")
    weight: int = Field(ge=1, description="Its weight (the problem's, or M).")
    score: int = Field(description="weight * rho, its part of the objective.")
    required: bool = Field(default=False, description="Whether the problem requires it.")
    witness: list[Witness] = Field(
        default_factory=list,
        description="The count(...) >= m and agent(...) instances its satisfaction relies on (earliest step "
        "for F and U, every step for G); an unsatisfied task has none.",
    )


class AgentPlan(AgentResult):
    """One agent's part of a plan: its trajectory (times 0..T_p) and its scores."""

    trajectory: list[str] = Field(description="Node id at every time 0..T_p.")


class SolverInfo(BaseModel):
    """The solver parameters actually used, so a plan can be reproduced."""

    model_config = ConfigDict(frozen=True)
    backend: str = Field(description="e.g. 'CP-SAT' or 'SCIP'.")
    ortools_version: str = Field(description="OR-Tools version that solved the problem.")
    random_seed: int = Field(description="Solver random seed used.")
    num_workers: int = Field(description="Solver threads requested.")
    time_limit_s: float = Field(description="Solver time limit in seconds.")
    parameters: dict[str, str | int | float | bool] = Field(
        default_factory=dict, description="Solver parameters set explicitly, by name."
    )


class Plan(BaseModel):
    """A group trajectory with its scores (docs/design.md §5)."""

    model_config = ConfigDict(frozen=True)
    status: PlanStatus = Field(
        description="optimal (proven), feasible (not proven optimal), infeasible, or unknown (none in time)."
    )
    objective: int | None = Field(description="Sum of P_j of the returned trajectory; null if no plan.")
    bound: float | None = Field(description="Proven upper bound on the optimal objective.")
    gap: float | None = Field(description="(bound - objective) / max(1, |objective|); 0 when optimal.")
    horizon: int = Field(description="The planning horizon T_p.")
    encoding: str = Field(description="The encoding that solved it: 'cpsat' or 'paper'.")
    solve_seconds: float = Field(description="Wall time of the solve, model building included.")
    agents: list[AgentPlan] = Field(
        default_factory=list, description="One entry per agent, in problem order."
    )
    team_tasks: list[TeamTaskResult] = Field(
        default_factory=list, description="One entry per team task, in problem order (docs/design.md §10)."
    )
    conflict: list[str] | None = Field(
        default=None,
        description="With status `infeasible`: ids of required tasks (agent ids for agents' tasks, team task "
        "ids) that cannot all hold together, none of them removable; otherwise null.",
    )
    solver: SolverInfo | None = Field(default=None, description="The solver parameters actually used.")
    collaboration: bool = Field(default=True, description="Whether CATs could hold through collaboration.")
    M: int | None = Field(
        default=None,
        description="The M the plan was scored with (`P_j = M * rho_j - J_j`): the problem's, or "
        "`max(50, T_p + 1)` where it set none; null only in plans stored before this field existed.",
    )
    executed_until: int | None = Field(
        default=None,
        description="For a replan (docs/design.md §9): the time k up to which the trajectories are the "
        "executed history, fixed; the plan proper starts after it. Null for a plan from time 0.",
    )

    @model_validator(mode="before")
    @classmethod
    def _m_from_the_scores(cls, data: Any) -> Any:
        """M need not be given: the scores determine it, since ``P_j + J_j = M * rho_j`` for every agent."""
        if not isinstance(data, dict) or data.get("M") is not None or not data.get("agents"):
            return data
        first = data["agents"][0]
        try:
            score = first if isinstance(first, dict) else first.model_dump()
            m = (int(score["performance"]) + int(score["motion_cost"])) * int(score["rho"])
        except (AttributeError, KeyError, TypeError, ValueError):
            return data  # a malformed agent: its own validation reports it
        return {**data, "M": m}


def conflict_text(task_ids: list[str] | None, quote: bool = False) -> str:
    """The conflict of an infeasible answer in words (docs/design.md §10.3): one task "cannot hold", two or
    more "cannot all hold together"."""
    names = [repr(t) if quote else t for t in task_ids or []]
    if len(names) == 1:
        return f"the required task {names[0]} cannot hold"
    return f"the required tasks {', '.join(names)} cannot all hold together"
