"""The experimenter's study panel in a Viser tab: create a participant, begin their protocol on
the tab's session, see the true modes of their order and each trial's outcome, pause, resume,
repeat the last trial, abort, export their archive, withdraw them (after a confirmation).

The participant follows the same protocol on the feedback page (web_assets/protocol.js), which
shows labels only; this panel is the experimenter's and names the modes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import viser

from app.live.protocol.registry import REST_SECONDS, NoProtocol, Study
from app.live.protocol.run import ExperimenterView, ProtocolRun
from app.live.session_api import SessionHandle
from app.loop.trial import TRIAL_LOOPS
from app.recording.recorder import RecordingUnavailable

Outcome = TypeVar("Outcome")


class StudyPanel:
    """The "Study" folder of one tab; `update` redraws its text (call it a few times a
    second); `notify(title, message)` shows a refusal."""

    def __init__(
        self,
        gui: viser.GuiApi,
        client: viser.ClientHandle,
        study: Study,
        session: SessionHandle,
        notify: Callable[[str, str], None],
    ) -> None:
        self.client, self.study, self.session, self.notify = client, study, session, notify
        with gui.add_folder("Study", expand_by_default=False):
            self.loops = gui.add_number("Loops per trial", TRIAL_LOOPS, min=2, max=100, step=1)
            self.rest = gui.add_number("Rest (s)", REST_SECONDS, min=0.0, max=600.0, step=5.0)
            create = gui.add_button("New participant", hint="The next numerical id; no name.")
            self.participant = gui.add_number("Participant id", 1, min=1, step=1)
            begin = gui.add_button(
                "Begin protocol", color="green", hint="On this session, from their first step."
            )
            controls = gui.add_button_group("Protocol", ("Pause", "Resume", "Repeat", "Abort"))
            export = gui.add_button("Export participant (zip)")
            withdraw = gui.add_button("Withdraw participant...", color="red")
            self.status = gui.add_markdown("No protocol on this session.")

        @create.on_click
        def _(_: viser.GuiEvent) -> None:
            row = self._do("New participant", lambda: study.create_participant(
                int(self.loops.value), float(self.rest.value)))  # fmt: skip
            if row is not None:
                # viser's setter of `value` is defined apart from its getter, which mypy reads
                # as a read-only property (as app.live.view.viewer._set_value says).
                self.participant.value = row.id  # type: ignore[misc]
                self.notify_ok("New participant", f"participant {row.id} created")

        @begin.on_click
        def _(_: viser.GuiEvent) -> None:
            self._do("Begin protocol", lambda: study.begin(self.pid, session))

        @controls.on_click
        def _(event: viser.GuiEvent) -> None:
            action = str(controls.value).lower()
            self._do(f"{action} protocol", lambda: getattr(self._run(), action)())

        @export.on_click
        def _(_: viser.GuiEvent) -> None:
            archive = self._do("Export", lambda: study.export(self.pid))
            if archive is not None:
                client.send_file_download(f"participant-{self.pid}.zip", archive)

        @withdraw.on_click
        def _(_: viser.GuiEvent) -> None:
            self._confirm_withdrawal(self.pid)

    @property
    def pid(self) -> int:
        return int(self.participant.value)

    def notify_ok(self, title: str, message: str) -> None:
        self.client.add_notification(title, message, color="green", auto_close_seconds=4.0)

    def update(self) -> None:
        try:
            run = self._run()
        except NoProtocol:
            return
        content = _describe(run.experimenter_view())
        if self.status.content != content:
            self.status.content = content

    def _run(self) -> ProtocolRun:
        return self.study.run_of(self.session.id)

    def _do(self, title: str, action: Callable[[], Outcome]) -> Outcome | None:
        """Run a study action for the GUI; a refusal is shown, never raised."""
        try:
            return action()
        except (ValueError, KeyError, RecordingUnavailable) as error:
            self.notify(title, str(error))
            return None

    def _confirm_withdrawal(self, pid: int) -> None:
        with self.client.gui.add_modal(f"Withdraw participant {pid}?") as modal:
            self.client.gui.add_markdown(
                f"Everything of participant **{pid}** is deleted: their trials, samples and "
                "answers. The deletion is logged. This cannot be undone."
            )
            typed = self.client.gui.add_number("Type their id to confirm", 0, step=1)
            delete = self.client.gui.add_button(f"Delete participant {pid}", color="red")
            cancel = self.client.gui.add_button("Cancel")

            @delete.on_click
            def _(_: viser.GuiEvent) -> None:
                done = self._do("Withdraw", lambda: self.study.withdraw(pid, int(typed.value)))
                if done is not None:
                    self.notify_ok("Withdrawn", f"participant {pid}: {done.trials} trials, "
                                   f"{done.answers} answers deleted")  # fmt: skip
                    modal.close()

            @cancel.on_click
            def _(_: viser.GuiEvent) -> None:
                modal.close()


def _describe(view: ExperimenterView) -> str:
    """The experimenter's view as markdown: the step, and the order with the true modes."""
    p = view.participant
    lines = [
        f"**Participant {p.participant}** · step **{p.step}**"
        + (" · **paused**" if p.paused else "")
        + (f" · rest {p.rest_left:.0f} s" if p.step == "rest" else ""),
        f"Now: trial {p.position} of {p.of}, {p.hand}, **{view.mode}** (label {p.label})",
        "",
        "| # | hand | mode | label | trials |",
        "|---|---|---|---|---|",
    ]
    for s in view.order:
        trials = ", ".join(
            f"#{tid} {outcome}" + (" (repeated)" if repeated else "")
            for tid, outcome, repeated in s.trials
        )
        lines.append(f"| {s.position} | {s.hand} | {s.mode} | {s.label} | {trials or '-'} |")
    return "\n".join(lines)
