"""The planner's exception tree, drawn once.

Every failure the planner reports is one of these; callers (the CLI, the service) map them to exit codes
and HTTP problems in one place each::

    PlannerError
    ├── FormulaSyntaxError   a task's text does not parse (position and caret snippet)
    ├── ProblemError         a problem fails validation (every issue, each with its field path)
    ├── TrajectoryError      a given group trajectory is malformed (wrong start, missing step, bad edge)
    └── SolveError           the solver could not produce a plan
        └── VerificationError  a solver's plan disagrees with the reference evaluator (a bug, never a result)
"""

from __future__ import annotations

from dataclasses import dataclass, field


class PlannerError(Exception):
    """Base of every error the planner raises on purpose."""


class FormulaSyntaxError(PlannerError):
    """A formula's text is not in the language of docs/design.md §3.1.

    ``position`` is the 0-based character offset of the offending character in ``text``; ``snippet`` is the
    text with a caret line under that character.
    """

    def __init__(self, message: str, text: str, position: int) -> None:
        self.message = message
        self.text = text
        self.position = max(0, min(position, len(text)))
        super().__init__(f"{message} at position {self.position}\n{self.snippet}")

    @property
    def snippet(self) -> str:
        """The text, cut to a window around the error, with a caret under the offending character."""
        start = max(0, self.position - 40)
        end = min(len(self.text), self.position + 40)
        prefix = "..." if start > 0 else ""
        suffix = "..." if end < len(self.text) else ""
        line = prefix + self.text[start:end] + suffix
        caret = " " * (len(prefix) + self.position - start) + "^"
        return f"{line}\n{caret}"


@dataclass(frozen=True)
class Issue:
    """One validation finding: where (a field path such as ``agents[1].task``) and what."""

    path: str
    message: str
    position: int | None = None
    """Character position inside a formula's text, when the issue is a formula syntax error."""
    snippet: str | None = None

    def render(self) -> str:
        where = self.path if self.position is None else f"{self.path} (position {self.position})"
        text = f"{where}: {self.message}"
        if self.snippet:
            text += "\n" + "\n".join("    " + line for line in self.snippet.splitlines())
        return text


@dataclass
class ProblemError(PlannerError):
    """A problem failed validation; ``issues`` lists every error found, not just the first.

    ``warnings`` are the warnings found in the same pass (legal oddities), so that one answer carries both.
    """

    issues: list[Issue] = field(default_factory=list)
    warnings: list[Issue] = field(default_factory=list)

    def __post_init__(self) -> None:
        super().__init__(self.__str__())

    def __str__(self) -> str:
        count = len(self.issues)
        head = f"{count} problem error{'s' if count != 1 else ''}"
        return head + ":\n" + "\n".join("  " + issue.render() for issue in self.issues)


class TrajectoryError(PlannerError):
    """A group trajectory given for evaluation breaks the motion rules or the problem's shape."""

    def __init__(self, message: str, path: str = "") -> None:
        self.message = message
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)


class SolveError(PlannerError):
    """The solver failed in a way that is not the caller's fault."""


class VerificationError(SolveError):
    """A solver's plan and the reference evaluator disagree: an internal bug, reported with both numbers."""

    def __init__(self, message: str, solver_objective: int | None, evaluator_objective: int | None) -> None:
        self.solver_objective = solver_objective
        self.evaluator_objective = evaluator_objective
        super().__init__(
            f"{message} (solver objective {solver_objective}, evaluator objective {evaluator_objective})"
        )
