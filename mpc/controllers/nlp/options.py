"""The exact CEC's options: the NLP and its solver, and the groups every MPC inherits."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ...options import option
from ..agents import AgentOptions
from ..candidates import CandidateOptions
from ..chance import ChanceOptions
from ..guide import GuideOptions
from ..shield import ShieldOptions
from ..terminal import TerminalOptions


@dataclass(frozen=True)
class NLPOptions(TerminalOptions, ChanceOptions, CandidateOptions, GuideOptions, AgentOptions, ShieldOptions):
    """Options of :class:`NonlinearMPC`: the NLP and its solver, and the groups it inherits (candidate plans on)."""

    GROUP: ClassVar[str] = "exact CEC"
    #: the NLP's own settings carry its prefix (as acados groups its options), so that no name means one thing
    #: here and another on the QP or GPI (``qp_max_iter``, ``qp_slack_penalty``, ``value_tol``); the old names
    #: still read, with a warning naming the new one, until 0.3.0
    ALIASES: ClassVar[dict[str, str]] = {
        "slack_penalty": "nlp_slack_penalty",
        "max_iter": "nlp_max_iter",
        "tol": "nlp_tol",
    }

    plugin: str = option(
        "ipopt",
        "'ipopt' (general sparse KKT, MUMPS) or 'fatrop' (Riccati over the stages)",
        choices=("ipopt", "fatrop"),
    )
    nlp_max_iter: int = option(100, "interior-point iterations allowed per solve", minimum=1)
    nlp_tol: float = option(1e-6, "the interior-point solver's convergence tolerance", minimum=0.0, exclusive=True)
    nlp_slack_penalty: float = option(
        1e3,
        "exact-penalty weight per unit of slack: the disc rows' in squared metres (||p - c||^2 >= R^2), the box "
        "rows' in metres",
        minimum=0.0,
        exclusive=True,
    )
    candidate_iters: int = option(
        0,
        "iterations allowed to each class besides the incumbent (0: nlp_max_iter); a candidate "
        "stopped there is judged by its rollout like the others and goes on from its iterate next step",
        minimum=0,
    )

    @classmethod
    def group_of(cls, name: str) -> str:
        return "candidate plans" if name == "candidate_iters" else super().group_of(name)

    def validate(self) -> None:
        super().validate()
        self.inert("candidate_iters", self.candidates_active, "without candidate plans", "set candidates=true")
