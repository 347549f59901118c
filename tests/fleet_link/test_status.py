"""STATUSTEXT assembly: single lines, MAVLink 2 chunked lines, bounded partial state."""

from pymavlink.dialects.v20 import common as m2

from fleet_link.status import StatusText, StatusTextAssembler


def _st(text: str, severity: int = 2, text_id: int = 0, chunk: int = 0):
    return m2.MAVLink_statustext_message(severity, text.encode("ascii"), text_id, chunk)


def _wire(msg):
    """The message as a receiver decodes it (NUL padding, bytes/str as pymavlink gives)."""
    enc = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    return m2.MAVLink(None).parse_buffer(msg.pack(enc))[0]


def test_a_single_message_is_one_line_with_its_severity():
    """id 0: the text (NUL padding dropped) and severity, straight away."""
    line = StatusTextAssembler().receive(_wire(_st("Arming denied: battery low", 2)))
    assert line == StatusText(2, "Arming denied: battery low")
    assert line.severity_name == "CRITICAL"


def test_chunks_sharing_an_id_join_in_chunk_order_and_end_on_a_short_chunk():
    """A 120-character text over three chunks (out of order) is returned once, whole."""
    text = "".join(chr(ord("a") + i % 26) for i in range(120))
    parts = [text[0:50], text[50:100], text[100:]]
    asm = StatusTextAssembler()
    assert asm.receive(_wire(_st(parts[1], 4, text_id=7, chunk=1))) is None
    assert asm.receive(_wire(_st(parts[0], 4, text_id=7, chunk=0))) is None
    assert asm.receive(_wire(_st(parts[2], 4, text_id=7, chunk=2))) == StatusText(4, text)
    # the id is free again: a new text with it starts afresh
    assert asm.receive(_wire(_st("short", 4, text_id=7))) == StatusText(4, "short")


def test_partial_texts_that_never_end_are_bounded():
    """A vehicle that never sends last chunks cannot grow the assembler past max_pending."""
    asm = StatusTextAssembler(max_pending=3)
    for text_id in range(1, 20):
        assert asm.receive(_wire(_st("x" * 50, 6, text_id=text_id))) is None
    assert len(asm._pending) == 3
    assert asm.receive(_wire(_st("end", 6, text_id=19, chunk=1))) == StatusText(6, "x" * 50 + "end")


def test_warning_and_error_levels_follow_mav_severity():
    """WARNING (4) and worse is a warning, ERROR (3) and worse an error; NOTICE (5) neither."""
    assert [(StatusText(s, "").is_warning, StatusText(s, "").is_error) for s in (2, 3, 4, 5)] == [
        (True, True), (True, True), (True, False), (False, False)]
