"""Event lines: one per event, key=value, syslog priority under the journal."""

from __future__ import annotations

import io
import logging
import os
import tempfile

import pytest

from carctl.daemon.logs import configure_logging, under_journal


@pytest.fixture(autouse=True)
def _root_level_restored() -> object:
    root = logging.getLogger()
    level = root.level
    yield
    root.setLevel(level)


def _configure(stream: io.StringIO | object, env: dict[str, str]) -> logging.Handler:
    return configure_logging("info", {"carctl.chatty": "error"}, stream=stream, env=env)  # type: ignore[arg-type]


def test_one_line_per_event_with_fields_and_levels() -> None:
    out = io.StringIO()
    handler = _configure(out, {})
    try:
        log = logging.getLogger("carctl.hw.vesc")
        log.info("port %s gone", "/dev/vesc", extra={"retry_s": 0.5})
        log.debug("not at info")
        logging.getLogger("carctl.chatty").warning("below its own level")
        try:
            raise ValueError("two\nlines")
        except ValueError:
            log.exception("decode failed")
    finally:
        logging.getLogger().removeHandler(handler)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2  # the traceback is folded into its event's line
    first = lines[0].split(" ", 1)[1]
    assert first == 'level=info logger=carctl.hw.vesc msg="port /dev/vesc gone" retry_s=0.5'
    assert lines[1].split(" ", 1)[1].startswith('level=error logger=carctl.hw.vesc msg="decode')
    assert 'exc="Traceback' in lines[1] and "\\n" in lines[1]


def test_configuring_twice_keeps_one_handler_and_leaves_others() -> None:
    root = logging.getLogger()
    before = list(root.handlers)
    a = configure_logging("info", stream=io.StringIO())
    b = configure_logging("warning", stream=io.StringIO())
    try:
        assert a not in root.handlers and b in root.handlers
        assert [h for h in root.handlers if h is not b] == before
    finally:
        root.removeHandler(b)


def test_under_the_journal_lines_carry_the_syslog_priority() -> None:
    with tempfile.TemporaryFile("w+") as stream:
        st = os.fstat(stream.fileno())
        env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert under_journal(stream, env)
        assert not under_journal(stream, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"})
        handler = _configure(stream, env)
        try:
            logging.getLogger("carctl.x").warning("battery low")
        finally:
            logging.getLogger().removeHandler(handler)
        stream.seek(0)
        assert stream.read() == '<4>level=warning logger=carctl.x msg="battery low"\n'


@pytest.mark.parametrize("value", ["", "abc", "1:", ":2"])
def test_a_malformed_journal_stream_is_not_the_journal(value: str) -> None:
    assert not under_journal(io.StringIO(), {"JOURNAL_STREAM": value})
