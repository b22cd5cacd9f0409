"""pythonfmu's Linux wrapper binary in an exported FMU, with its exit hook switched off.

pythonfmu 0.7.0's wrapper (`binaries/linux64/<model>.so`) keeps its embedded-Python state in a
static `std::shared_ptr` and also resets that pointer in an ELF destructor
(`__attribute__((destructor)) onLibraryUnload` -> `finalizePythonInterpreter`). When the host
process exits (`dlclose` never unloads the library: it has `STB_GNU_UNIQUE` symbols), the C++
runtime destroys the static first, which frees the shared state's 128-byte block, and the ELF
destructor then runs on the destroyed pointer: it decrements a counter inside the freed block
(`lock xadd -1, 8(block)`). Where glibc has put that block on a free list, offset 8 is the list's
back pointer, and the host aborts at a later free with "corrupted double-linked list" (exit status
134), after all its FMI work is done. Seen in a fresh fmpy master in 16 of 45 runs (three at once,
each with a cold compile); valgrind reports the read of the freed block in
`finalizePythonInterpreter` (docs/system.md, "The host's exit").

`without_exit_hook` changes that binary only, known by its SHA-256 (another pythonfmu's is reported
and left as it is), and makes `finalizePythonInterpreter` return at once: an x86-64 `ret` as its
first instruction, after the `endbr64` landing pad where it starts with one (so that an indirect
call through the PLT still lands on it with indirect-branch tracking on). The static's own
destructor still releases the state once, as it should; on Linux nothing else calls
`finalizePythonInterpreter`. The Windows DLL is left as it is: there, `DllMain`'s detach runs
before the runtime destroys the static, so the pointer is reset first and destroyed empty.
"""

import hashlib
import io
import os
import zipfile

from elftools.elf.constants import P_FLAGS
from elftools.elf.elffile import ELFFile

from ..io.outputs import replacing

EXIT_HOOK = "finalizePythonInterpreter"
RET = b"\xc3"  # x86-64 `ret`
ENDBR64 = b"\xf3\x0f\x1e\xfa"  # the landing pad of an indirect call (CET)
# SHA-256 of the wrapper binaries analysed above: pythonfmu 0.7.0's
# `resources/binaries/linux64/libpythonfmu-export.so` as pythonfmu ships it, and the same with
# the exit hook switched off. Another binary (another pythonfmu) is left as it is and reported:
# its exit path has to be read again before it is changed.
UNPATCHED = "4be156a552c16f30eb4395805c59855d8d4086056d0f165442565f6c5fbac0c9"
PATCHED = "808689806994c9ac5b7ce4b0ffb1bb801cb50b5718e7d93bfc3d1131feabd2c9"


def exit_hook_offset(binary: bytes) -> int | None:
    """The file offset of `finalizePythonInterpreter`'s first instruction in an x86-64 ELF
    shared library: the exported function's address in its executable load segment; None where
    the library defines no such function."""
    elf = ELFFile(io.BytesIO(binary))
    if elf["e_machine"] != "EM_X86_64":
        return None
    dynsym = elf.get_section_by_name(".dynsym")
    symbols = dynsym.get_symbol_by_name(EXIT_HOOK) if dynsym is not None else None
    functions = [
        sym
        for sym in symbols or ()
        if sym["st_info"]["type"] == "STT_FUNC" and sym["st_shndx"] != "SHN_UNDEF"
    ]
    if len(functions) != 1:
        return None
    address = functions[0]["st_value"]
    for segment in elf.iter_segments("PT_LOAD"):
        start = segment["p_vaddr"]
        executable = segment["p_flags"] & P_FLAGS.PF_X
        if executable and start <= address < start + segment["p_filesz"]:
            return address - start + segment["p_offset"]
    return None


def without_exit_hook(binary: bytes) -> bytes | None:
    """pythonfmu 0.7.0's wrapper `binary` with `finalizePythonInterpreter` returning at once
    (the binary itself where that is done already); None for any other binary."""
    digest = hashlib.sha256(binary).hexdigest()
    if digest == PATCHED:
        return binary
    offset = exit_hook_offset(binary) if digest == UNPATCHED else None
    if offset is None:
        return None
    if binary[offset : offset + len(ENDBR64)] == ENDBR64:
        offset += len(ENDBR64)
    return binary[:offset] + RET + binary[offset + 1 :]


def patch_fmu(path) -> list[str]:
    """Rewrite the FMU at `path` with the exit hook of its Linux wrapper binaries switched off
    (`without_exit_hook`). Returns the names of the wrapper binaries it does not know, which it
    leaves as they are. The FMU is rewritten only where a binary changes: the new archive is
    written beside it and then replaces it, so a failure leaves the FMU as it was."""
    path = os.fspath(path)
    with zipfile.ZipFile(path) as src:
        comment = src.comment
        members = [(info, src.read(info.filename)) for info in src.infolist()]
    unknown, changed = [], False
    for i, (info, data) in enumerate(members):
        if info.filename.startswith("binaries/linux64/") and info.filename.endswith(".so"):
            patched = without_exit_hook(data)
            if patched is None:
                unknown.append(info.filename)
            elif patched != data:
                members[i] = (info, patched)
                changed = True
    if changed:
        with replacing(path) as tmp, zipfile.ZipFile(tmp, "w") as dst:
            dst.comment = comment
            for info, data in members:
                dst.writestr(info, data)
    return unknown
