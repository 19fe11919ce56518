"""The experimenter's study panel in a Viser tab: create a participant, begin their protocol on
the tab's session, see the true modes of their order and each trial's outcome, pause, resume,
repeat the last trial, abort, export their archive, withdraw them (after a confirmation).

The participant follows the same protocol on the feedback page (web_assets/protocol.js), which
shows labels only; this panel is the experimenter's and names the modes.
"""

from __future__ import annotations

import html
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
            self.status = gui.add_html(_html_block("No protocol on this session."))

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


CELL = "padding: 2px 8px; border-bottom: 1px solid rgba(128, 128, 128, 0.35); text-align: left"
"""Style of the order table's cells: padded and ruled, so that its columns stand apart."""
ORDER_COLUMNS = ("#", "hand", "mode", "label", "trials")


def _html_block(inner: str) -> str:
    """`inner` (HTML) padded as the GUI's markdown is."""
    return f'<div style="padding: 0 0.75em; font-size: 0.875em; line-height: 1.5">{inner}</div>'


def _describe(view: ExperimenterView) -> str:
    """The experimenter's view as HTML: where the protocol is, and the order with the true
    modes, one row per trial of it, in a table whose cells are padded apart."""
    p = view.participant
    lines = [f"<b>Participant {p.participant}</b>"]
    if p.step == "done":
        lines.append(f"Protocol <b>done</b>: all {p.of} trials and the end questionnaire")
    elif p.step == "aborted":
        lines.append("Protocol <b>aborted</b>")
    elif p.step == "final":
        lines.append(f"All {p.of} trials done · the end questionnaire is open")
    else:
        state = f"step <b>{p.step}</b>" + (" · <b>paused</b>" if p.paused else "")
        if p.step == "rest":
            state += f" · rest {p.rest_left:.0f} s"
        lines.append(state)
        when = "Next" if p.step == "rest" else "Now"
        lines.append(
            f"{when}: trial {p.position} of {p.of}, {html.escape(p.hand)}, "
            f"<b>{html.escape(view.mode)}</b> (label {html.escape(p.label)})"
        )
    head = "".join(f'<th style="{CELL}">{name}</th>' for name in ORDER_COLUMNS)
    rows = []
    for s in view.order:
        trials = ", ".join(
            f"#{tid} {outcome}" + (" (repeated)" if repeated else "")
            for tid, outcome, repeated in s.trials
        )
        cells = (str(s.position), s.hand, s.mode, s.label, trials or "-")
        rows.append(
            "<tr>" + "".join(f'<td style="{CELL}">{html.escape(c)}</td>' for c in cells) + "</tr>"
        )
    table = (
        f'<table style="border-collapse: collapse; margin-top: 0.5em"><tr>{head}</tr>'
        + "".join(rows)
        + "</table>"
    )
    return _html_block("<br>".join(lines) + table)
