"""The upload accepts only formats a registered reader opens (the API process cannot import the readers)."""

from __future__ import annotations

from traceforge.service.upload import UPLOAD_EXTS, safe_name
from traceforge.io.readers import file_exts, readers


def test_every_upload_extension_is_a_registered_readers():
    accepted = {e for exts in UPLOAD_EXTS.values() for e in exts}
    assert accepted <= file_exts(), accepted - file_exts()
    by_ext = {e: r.kind for r in readers() for e in r.file_exts}
    assert {by_ext[e] for e in accepted} == {"video", "mcap"}


def test_a_stored_upload_name_is_opened_by_the_reader_of_its_content(tmp_path):
    for kind, exts in UPLOAD_EXTS.items():
        name = safe_name("upload.bin", kind)  # a name that says nothing gets the container's extension
        assert name.endswith(exts[0])
        path = tmp_path / name
        path.write_bytes(b"")
        assert [r.kind for r in readers() if r.file_exts and r.detect(path)] == ["mcap" if kind == "mcap" else "video"]
