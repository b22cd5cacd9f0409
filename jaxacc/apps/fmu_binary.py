"""pythonfmu's Linux wrapper binary in an exported FMU, with its exit hook switched off.

pythonfmu 0.7.0's wrapper (`binaries/linux64/<model>.so`) keeps its embedded-Python state in a
static `std::shared_ptr` and also resets that pointer in an ELF destructor
(`__attribute__((destructor)) onLibraryUnload` -> `finalizePythonInterpreter`). When the host
process exits (or unloads the library), the C++ runtime destroys the static first, which frees the
shared state's 128-byte block, and the ELF destructor then runs on the destroyed pointer: it
decrements a counter inside the freed block (`lock xadd -1, 8(block)`). Where glibc has put that
block on a free list, offset 8 is the list's back pointer, and the host aborts at a later free with
"corrupted double-linked list" (exit status 134), after all its FMI work is done. Seen in a fresh
fmpy master in 16 of 45 runs (three at once, each with a cold compile); valgrind reports the read of
the freed block in `finalizePythonInterpreter` (docs/system.md, "The host's exit").

`without_exit_hook` makes `finalizePythonInterpreter` return at once: an x86-64 `ret` as its
first instruction, after the `endbr64` landing pad where it starts with one (so that an indirect
call through the PLT still lands on it with indirect-branch tracking on). The static's own
destructor still releases the state once, as it should; on Linux nothing else calls
`finalizePythonInterpreter`. The Windows DLL is left as it is: there, `DllMain`'s detach runs
before the runtime destroys the static, so the pointer is reset first and destroyed empty.
"""

import io
import zipfile

from elftools.elf.elffile import ELFFile

EXIT_HOOK = "finalizePythonInterpreter"
RET = b"\xc3"  # x86-64 `ret`
ENDBR64 = b"\xf3\x0f\x1e\xfa"  # the landing pad of an indirect call (CET)


def exit_hook_offset(binary: bytes) -> int | None:
    """The file offset of `finalizePythonInterpreter`'s first instruction in an x86-64 ELF
    shared library, or None where the library has no such exported function."""
    elf = ELFFile(io.BytesIO(binary))
    if elf["e_machine"] != "EM_X86_64":
        return None
    dynsym = elf.get_section_by_name(".dynsym")
    symbols = dynsym.get_symbol_by_name(EXIT_HOOK) if dynsym is not None else None
    if not symbols or symbols[0]["st_value"] == 0:
        return None
    address = symbols[0]["st_value"]
    for segment in elf.iter_segments("PT_LOAD"):
        start = segment["p_vaddr"]
        if start <= address < start + segment["p_filesz"]:
            return address - start + segment["p_offset"]
    return None


def without_exit_hook(binary: bytes) -> bytes:
    """`binary` with `finalizePythonInterpreter` returning at once (unchanged where it has none)."""
    offset = exit_hook_offset(binary)
    if offset is None:
        return binary
    if binary[offset : offset + len(ENDBR64)] == ENDBR64:
        offset += len(ENDBR64)
    return binary[:offset] + RET + binary[offset + 1 :]


def patch_fmu(path) -> list[str]:
    """Rewrite the FMU at `path` with the exit hook of each Linux wrapper binary switched off;
    returns the names of the members it changed."""
    with zipfile.ZipFile(path) as src:
        members = [(info, src.read(info.filename)) for info in src.infolist()]
    changed = []
    with zipfile.ZipFile(path, "w") as dst:
        for info, data in members:
            if info.filename.startswith("binaries/linux64/") and info.filename.endswith(".so"):
                patched = without_exit_hook(data)
                if patched != data:
                    changed.append(info.filename)
                data = patched
            dst.writestr(info, data)
    return changed
