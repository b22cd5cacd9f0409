"""`jaxacc.apps.fmu_binary`: the exit fix of pythonfmu's Linux wrapper binary, on pythonfmu's own
binary packed into a small archive (the exported FMU's binary: tests/test_fmu.py)."""

import zipfile

import pytest
from helpers import pythonfmu_linux_wrapper

from jaxacc.apps.fmu_binary import ENDBR64, RET, exit_hook_offset, patch_fmu, without_exit_hook

pytest.importorskip("pythonfmu")

ORIGINAL = pythonfmu_linux_wrapper()
SO = "binaries/linux64/Model.so"
MEMBERS = {  # name -> (bytes, compression)
    "modelDescription.xml": (b"<fmiModelDescription/>", zipfile.ZIP_DEFLATED),
    SO: (ORIGINAL, zipfile.ZIP_DEFLATED),
    "binaries/win64/Model.dll": (b"MZ not patched", zipfile.ZIP_STORED),
}


def _fmu(path, so=ORIGINAL):
    with zipfile.ZipFile(path, "w") as z:
        for i, (name, (data, compression)) in enumerate(MEMBERS.items()):
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 2, 3, 4, 6 + 2 * i))
            info.compress_type = compression
            z.writestr(info, so if name == SO else data)
    return path


def test_known_binary_returns_after_its_landing_pad():
    """pythonfmu 0.7.0's wrapper: one byte changed, `ret` right after the exit hook's
    `endbr64`; a second pass changes nothing more."""
    patched = without_exit_hook(ORIGINAL)
    at = exit_hook_offset(ORIGINAL)
    assert patched is not None and at is not None
    assert ORIGINAL[at : at + 4] == ENDBR64 and patched[at + 4 : at + 5] == RET
    assert sum(a != b for a, b in zip(patched, ORIGINAL, strict=True)) == 1
    assert without_exit_hook(patched) == patched


def test_patch_keeps_every_member_and_reports_nothing(tmp_path):
    fmu = _fmu(tmp_path / "m.fmu")
    assert patch_fmu(fmu) == []
    with zipfile.ZipFile(fmu) as z:
        infos = {i.filename: i for i in z.infolist()}
        assert list(infos) == list(MEMBERS)
        for i, (name, (data, compression)) in enumerate(MEMBERS.items()):
            assert infos[name].compress_type == compression
            assert infos[name].date_time == (2020, 1, 2, 3, 4, 6 + 2 * i)
            if name != SO:
                assert z.read(name) == data
        assert z.read(SO) == without_exit_hook(ORIGINAL)
    assert [p.name for p in tmp_path.iterdir()] == ["m.fmu"]
    patched = fmu.read_bytes()
    assert patch_fmu(fmu) == [] and fmu.read_bytes() == patched  # patched already: as it is


def test_unknown_binary_is_reported_and_left_as_it_is(tmp_path):
    """Another binary (here pythonfmu's with one other byte changed: its exit hook still found)
    is not touched: its exit path has not been read."""
    other = ORIGINAL[:-1] + bytes([ORIGINAL[-1] ^ 1])
    assert exit_hook_offset(other) is not None and without_exit_hook(other) is None
    fmu = _fmu(tmp_path / "m.fmu", so=other)
    before = fmu.read_bytes()
    assert patch_fmu(fmu) == [SO]
    assert fmu.read_bytes() == before


def test_a_failure_leaves_the_fmu_as_it_was(tmp_path, monkeypatch):
    """Interrupted while writing the new archive (after the first member): the FMU is the old
    one, complete, and no temporary file is left."""
    fmu = _fmu(tmp_path / "m.fmu")
    before = fmu.read_bytes()
    writestr = zipfile.ZipFile.writestr

    def interrupted(self, info, data, *args, **kwargs):
        if getattr(info, "filename", info) == SO:
            raise KeyboardInterrupt
        return writestr(self, info, data, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "writestr", interrupted)
    with pytest.raises(KeyboardInterrupt):
        patch_fmu(fmu)
    assert fmu.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.fmu"]
