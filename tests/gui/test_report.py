"""The HTML report: every iteration and channel, embedded images, verdict, model, settings."""

from __future__ import annotations

import base64
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from rigdrive.report import convergence, write_report
from rigdrive.session import Session


class _Tables(HTMLParser):
    """Rows of every ``table.metrics`` as lists of cell texts."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self._cell: list[str] | None = None
        self._in_metrics = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "table":
            self._in_metrics = ("class", "metrics") in attrs
            if self._in_metrics:
                self.tables.append([])
        elif tag == "tr" and self._in_metrics:
            self.tables[-1].append([])
        elif tag in ("td", "th") and self._in_metrics:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell))
            self._cell = None
        elif tag == "table":
            self._in_metrics = False

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


@pytest.fixture(scope="module")
def report(run_session: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Session]:
    session = Session.open(run_session)
    path = write_report(session, tmp_path_factory.mktemp("report") / "report.html")
    return path.read_text(encoding="utf-8"), session


def test_tables_hold_every_iteration_and_channel(report: tuple[str, Session]) -> None:
    document, session = report
    parser = _Tables()
    parser.feed(document)
    rms_table, damage_table = parser.tables
    series = convergence(session.entries)
    for table, values, scale, digits in ((rms_table, series.rms_error, 100, 2),
                                         (damage_table, series.damage_ratio, 1, 3)):
        header = table[0]
        assert [h.removesuffix(" (control)") for h in header[1:-1]] == list(series.channels)
        assert [int(row[0]) for row in table[1:]] == [e.iteration for e in session.entries]
        for column, row in enumerate(table[1:]):
            assert [float(cell) for cell in row[1:-1]] == pytest.approx(
                list(scale * values[:, column]), abs=0.6 * 10.0**-digits)
            assert row[-1] == session.entries[column].verdict


def test_verdict_model_and_settings_are_stated(report: tuple[str, Session]) -> None:
    document, session = report
    assert session.verdict is not None and session.verdict in document
    assert session.model.name in document
    assert f"{session.model.rig.stroke:g}" in document
    for key in session.settings.as_dict():
        assert f">{key}<" in document


def test_images_are_embedded_pngs(report: tuple[str, Session]) -> None:
    document, _ = report
    images = re.findall(r'<img alt="[^"]*" src="data:image/png;base64,([A-Za-z0-9+/=]+)"',
                        document)
    assert len(images) == 5
    for encoded in images:
        assert base64.b64decode(encoded).startswith(b"\x89PNG\r\n\x1a\n")
    assert "http://" not in document and "https://" not in document


def test_report_of_a_session_still_iterating(new_session: object, tmp_path: Path) -> None:
    assert callable(new_session)
    session = new_session(3)
    document = write_report(session, tmp_path / "r.html").read_text()
    assert "No iteration has a response yet" in document
    assert "still iterating" in document
