"""replay_bag: a bag through the trainer with every validator, as ``marlspec replay`` runs it."""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from marlspec.checks.exceptions import exception_findings
from marlspec.checks.findings import Finding, Mode
from marlspec.conformance.report import CheckResult, CheckStatus, Report, clause_checks
from marlspec.errors import ContractViolation, StepTimeout
from marlspec.spec.clauses import CLAUSES, Family
from marlspec.trainer.trainer import Trainer

from .agreement import AgentAgreement, AgreementMeter
from .digest import StepDataDigest
from .env import LoggedActionAgent, RosbagReplayEnv
from .errors import EpisodeCut, NotARecording, ReplayError
from .mapping import RecordedRunMapping, ReplayMapping
from .typedefs import TypeChoice

__all__ = ["REPLAY_FAMILIES", "ReplayMode", "ReplayResult", "replay_bag"]

REPLAY_FAMILIES = (Family.EV, Family.TC, Family.API, Family.SP, Family.EXC, Family.BAG)
"""The clause families a replay checks."""


class ReplayMode(enum.StrEnum):
    """Whose actions make the joint action."""

    LOGGED = "logged"
    """The bag's logged actions."""
    EVALUATION = "evaluation"
    """An agent's; the logged ones are compared with them."""


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """What a replay found.

    Attributes:
        bag: the bag path.
        storage: ``"mcap"`` or ``"sqlite3"``.
        kind: ``"topics"`` or ``"recorded"`` (empty when the bag could not be loaded).
        mode: logged-action or evaluation mode.
        transitions: StepData records replayed.
        episodes: episodes begun.
        digest: SHA-256 of the canonical StepData stream (:class:`StepDataDigest`); empty when
            the bag could not be replayed (the JSON report then has ``null``).
        findings: BAG findings of the bag and every finding of the trainer's validators.
        agreement: per agent, in evaluation mode.
        status: how the trainer's run ended (``"not run"`` when the bag could not be loaded).
    """

    bag: str
    storage: str
    kind: str
    mode: ReplayMode
    transitions: int
    episodes: int
    digest: str
    findings: tuple[Finding, ...]
    agreement: Mapping[str, AgentAgreement] = field(default_factory=dict)
    status: str = "not run"

    def report(self) -> Report:
        """The findings as a :class:`~marlspec.conformance.Report` (``marlspec replay --json``)."""
        ran = self.status != "not run"
        checks: list[CheckResult] = []
        for family in REPLAY_FAMILIES:
            ids = [c for c in CLAUSES if CLAUSES[c].family is family]
            if ran or family is Family.BAG:
                checks += clause_checks(ids, self.findings)
            else:
                checks += [
                    CheckResult(c, CheckStatus.SKIP, "the bag could not be replayed") for c in ids
                ]
        meta: dict[str, Any] = {
            "transitions": self.transitions,
            "episodes": self.episodes,
            "digest": self.digest or None,
            "mode": self.mode.value,
            "kind": self.kind,
            "storage": self.storage,
            "status": self.status,
        }
        if self.agreement:
            meta["agreement"] = {a: r.to_json() for a, r in self.agreement.items()}
        return Report(self.bag, self.findings, tuple(checks), meta=meta)


def _checkpoint_findings(
    checkpoints: tuple[tuple[int, str], ...], digest: StepDataDigest
) -> list[Finding]:
    found = []
    last = max((steps for steps, _ in checkpoints), default=None)
    if last is None:  # a BagRecorder writes one with every chunk: they were taken out
        found.append(
            Finding(
                "BAG-7",
                f"the recording holds no checkpoint (a BagRecorder writes one with every chunk): "
                f"its {digest.count} transitions cannot be checked against the digests it was "
                "written with",
            )
        )
    elif last < digest.count:  # its last chunk ends with one: the transitions after it are new
        found.append(
            Finding(
                "BAG-7",
                f"the replay made {digest.count} transitions, the recording's last checkpoint "
                f"is after {last}: the {digest.count - last} after it were never checked (its "
                "last checkpoint was taken out, or transitions were added)",
            )
        )
    for steps, expected in checkpoints:
        got = digest.checkpoints.get(steps)
        if steps == 0:
            continue
        if got is None:
            found.append(
                Finding(
                    "BAG-7",
                    f"the recording has a checkpoint after {steps} transitions; the "
                    f"replay stopped at {digest.count}",
                )
            )
        elif got != expected:
            found.append(
                Finding(
                    "BAG-7",
                    f"after {steps} transitions the replay's StepData digest is "
                    f"{got[:16]}..., the recording's checkpoint says {expected[:16]}...: the "
                    "recording was altered or a transition was lost",
                )
            )
    return found


def replay_bag(
    path: str | Path,
    mapping: ReplayMapping | str | Path | None = None,
    *,
    agent: Any = None,
    validation: Mode | str = Mode.COLLECT,
    atol: float = 1e-6,
    callbacks: Sequence[object] = (),
    interrupts: bool = False,
    types: TypeChoice | None = None,
) -> ReplayResult:
    """Replay the bag at ``path`` through a :class:`~marlspec.Trainer` with every validator.

    Args:
        path: the bag.
        mapping: a mapping or a mapping file; ``None``: the bag is a marlspec recording.
        agent: ``None`` for logged-action mode; an agent (anything with ``get_action``) for
            evaluation mode.
        validation: the validators' mode (``"collect"``: every finding, the whole bag).
        atol: tolerance under which numeric actions agree with the logged ones.
        callbacks: more trainer callbacks, after the digest (a
            :class:`~marlspec.replay.dump.TransitionDump`, a recorder...); none is called when
            the bag cannot be loaded.
        interrupts: count a ``SystemExit`` or ``KeyboardInterrupt`` the agent raises as EXC-2
            (true in ``marlspec replay --agent``'s child, where no interrupt comes from the user).
        types: definitions that override the bag's (``.msg`` files, the typestore's; BAG-11).

    Returns:
        The result; a bag that breaks BAG-1 to BAG-4 gives its findings and no transition.

    Raises:
        ReplayError: a missing path, a file that is not a bag, an invalid mapping, rosbags
            missing.
    """
    mode = ReplayMode.LOGGED if agent is None else ReplayMode.EVALUATION
    try:
        env = RosbagReplayEnv(
            path, RecordedRunMapping() if mapping is None else mapping, exact=True, types=types
        )
    except NotARecording as err:
        if mapping is None:
            raise ReplayError(
                f"{path} is not a marlspec recording (no /marlspec topics); pass a mapping "
                "(--mapping FILE) that says which topics make the transitions"
            ) from err
        return ReplayResult(str(path), "", "", mode, 0, 0, "", err.findings)
    except ContractViolation as err:
        return ReplayResult(str(path), "", "", mode, 0, 0, "", err.findings)
    digest = StepDataDigest(at=[steps for steps, _ in env.checkpoints])
    meter = AgreementMeter(atol)
    trainer = Trainer(
        env,
        LoggedActionAgent(env) if agent is None else agent,
        [digest, *([] if agent is None else [meter]), *callbacks],
        validation=validation,
        recoverable=(StepTimeout, EpisodeCut),
    )
    with trainer:
        summary = trainer.run(env.num_episodes, seed=0, raise_on_failure=False)
    kept = [e for e in summary.exceptions if not isinstance(e.error, EpisodeCut)]
    findings = [
        *env.findings,
        *trainer.findings.findings,
        *exception_findings(kept, known=trainer.findings.findings, interrupts=interrupts),
    ]
    if agent is None and env.kind == "recorded":
        findings += _checkpoint_findings(env.checkpoints, digest)
    return ReplayResult(
        str(path),
        env.storage.value,
        env.kind,
        mode,
        digest.count,
        summary.episodes,
        digest.hexdigest,
        tuple(findings),
        meter.results() if agent is not None else {},
        summary.status.value,
    )
