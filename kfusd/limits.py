"""Input limits: what kfusd refuses *before* reading or allocating, so that an input too large for the machine
gets a one-line :class:`~kfusd.errors.InputError` (exit 2) instead of a MemoryError, swapping or the OOM killer.

Readers call, in this order:

1. :func:`check_file_size` before reading a file (any input file, .bin buffers and USD layers included):
   refuses files over :data:`MAX_INPUT_BYTES` (4 GiB; ``KFUSD_MAX_INPUT_BYTES`` overrides).
2. :func:`check_memory` with an estimate of the peak memory a step will need, before the step: refuses when the
   estimate exceeds :func:`memory_budget` (``KFUSD_MAX_MEMORY`` if set, else :data:`MEMORY_SHARE` of what
   :func:`available_memory` reports).
3. :func:`check_count` for element counts a file *claims* (keys, joints, accessor elements) before allocating
   arrays of that size: refuses counts over :data:`MAX_ELEMENTS` (2**31) or whose arrays would not fit the
   budget.

Estimates are deliberately simple multiples, measured on real files (see docs/robustness.md): a refusal says
how much was needed and how much was available, and names the environment variable that changes the limit.
"""

from __future__ import annotations

import io
import os
import re
import stat
from pathlib import Path

from kfusd.errors import InputError, UsageError

GiB = 1024**3
MiB = 1024**2

MAX_INPUT_BYTES = 4 * GiB
"""Largest input file kfusd reads (bytes), whatever the memory: 4 GiB. ``KFUSD_MAX_INPUT_BYTES`` overrides."""

MAX_ELEMENTS = 2**31
"""Most elements (keys x components, or array entries) one file may claim for one array: 2**31."""

MEMORY_SHARE = 0.8
"""Share of the available memory one kfusd process plans to use (the rest: the interpreter, libraries, other
processes)."""

BVH_MEMORY_PER_BYTE = 16
"""Peak memory of :func:`kfusd.io.bvh.read_bvh` per byte of BVH text: 13.4-13.7 measured with tracemalloc on the
CMU clips of the corpus (the text, its lines, one Python float per value, the float64 arrays), rounded up."""

JSON_MEMORY_PER_BYTE = 12
"""Peak memory of :func:`json.loads` per byte of JSON (dicts, lists, floats, strings), rounded up."""

JOINT_PATH_CHARS_PER_BYTE = 128
"""Most characters the joints' full paths (``Hips/Spine/.../Hand``: how UsdSkel names every joint, in the
Skeleton's and the SkelAnimation's ``joints``) may add up to per byte of a BVH file, plus
:data:`JOINT_PATH_CHARS_FREE`. The sum grows with the square of a chain's depth: a 1.6 MB BVH holding a
10,000-deep chain made 300 million characters per array, a 587 MB usda and a 1.9 GB peak; a 5,000-deep chain
(1 MB) stays under it."""

JOINT_PATH_CHARS_FREE = 16 * 2**20
"""Joint path characters any file may use whatever its size (16 Mi)."""

REDUCTION_BYTES_PER_TRACK = 24 * 1024
"""What the reduction and error measurement hold per track whatever its length (its arrays, candidates, report
rows): a lower estimate, measured at about 39 KB per track on 20,000 channels sharing one sampler."""

REDUCTION_BYTES_PER_SAMPLE_COMPONENT = 100
"""And per component of each track at each of its clip's sample times (every track is evaluated there)."""

_UNITS = {"": 1, "b": 1, "k": 1000, "kb": 1000, "kib": 1024, "m": 1000**2, "mb": 1000**2, "mib": MiB}
_UNITS |= {"g": 1000**3, "gb": 1000**3, "gib": GiB, "t": 1000**4, "tb": 1000**4, "tib": 1024**4}


def parse_bytes(text: str) -> int:
    """Bytes from ``"512MB"``, ``"1.5GiB"``, ``"4g"`` or a plain integer. ValueError on anything else."""
    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?)\s*([A-Za-z]*)\s*", text)
    if not m or m.group(2).lower() not in _UNITS:
        raise ValueError(f"{text!r} is not a size (examples: 500MB, 2GiB, 1000000)")
    return int(float(m.group(1)) * _UNITS[m.group(2).lower()])


def format_bytes(n: float) -> str:
    """``1.5 GiB``, ``12 MiB``, ``800 B``."""
    for unit, size in (("TiB", 1024**4), ("GiB", GiB), ("MiB", MiB), ("KiB", 1024)):
        if n >= size:
            value = n / size
            return f"{value:.1f} {unit}" if value < 10 else f"{value:.0f} {unit}"
    return f"{int(n)} B"


def _env_bytes(name: str) -> int | None:
    raw = os.environ.get(name)
    if raw is None or not raw.strip():
        return None
    try:
        return parse_bytes(raw)
    except ValueError as e:
        raise UsageError(None, f"{name}: {e}") from None


def max_input_bytes() -> int:
    """:data:`MAX_INPUT_BYTES`, or ``KFUSD_MAX_INPUT_BYTES`` when set."""
    value = _env_bytes("KFUSD_MAX_INPUT_BYTES")
    return MAX_INPUT_BYTES if value is None else value


# --------------------------------------------------------------------------------------------- memory


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_available() -> int | None:
    """Limit minus usage of this process's memory cgroup (v2, else v1); None when unlimited or unknown."""
    try:
        lines = Path("/proc/self/cgroup").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, rel = parts
        rel = rel.lstrip("/")
        if controllers == "":  # cgroup v2: walk up, the tightest limit wins
            best = None
            d = Path("/sys/fs/cgroup") / rel
            while True:
                limit, usage = _read_int(d / "memory.max"), _read_int(d / "memory.current")
                if limit is not None and usage is not None:
                    best = min(best, limit - usage) if best is not None else limit - usage
                if d == Path("/sys/fs/cgroup") or d.parent == d:
                    break
                d = d.parent
            if best is not None:
                return max(best, 0)
        elif "memory" in controllers.split(","):
            for base in (Path("/sys/fs/cgroup/memory") / rel, Path("/sys/fs/cgroup/memory")):
                limit, usage = _read_int(base / "memory.limit_in_bytes"), _read_int(base / "memory.usage_in_bytes")
                if limit is not None and usage is not None and limit < 2**60:
                    return max(limit - usage, 0)
    return None


def _address_space_available() -> int | None:
    """RLIMIT_AS (soft) minus this process's current virtual size; None when unlimited."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[0])
        used = pages * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        used = 0
    return max(soft - used, 0)


def available_memory() -> int | None:
    """Bytes this process can still allocate: the least of the kernel's MemAvailable, the memory cgroup's limit
    minus its usage, and RLIMIT_AS minus the current address space. None where none of them is known."""
    found = [v for v in (_meminfo_available(), _cgroup_available(), _address_space_available()) if v is not None]
    if not found:
        try:
            found = [os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")]
        except (AttributeError, ValueError, OSError):
            return None
    return min(found)


def memory_budget() -> int | None:
    """Bytes one step may plan to use: ``KFUSD_MAX_MEMORY`` if set, else :data:`MEMORY_SHARE` of
    :func:`available_memory`; None when unknown (no check)."""
    explicit = _env_bytes("KFUSD_MAX_MEMORY")
    if explicit is not None:
        return explicit
    available = available_memory()
    return None if available is None else int(available * MEMORY_SHARE)


# --------------------------------------------------------------------------------------------- checks


def _kind_of(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISDIR, "a folder"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def check_regular(path: str | os.PathLike[str], st: os.stat_result, what: str = "file") -> None:
    """InputError unless ``st`` (of ``path``, symlinks followed) is a regular file. A FIFO or a device passes a
    size check at 0 bytes and then blocks forever (a FIFO with no writer) or never ends (``/dev/zero``)."""
    if not stat.S_ISREG(st.st_mode):
        name = "it" if what == "file" else what
        raise InputError(path, f"{name} is {_kind_of(st.st_mode)}; kfusd reads only regular files")


def check_file_size(path: str | os.PathLike[str], what: str = "file") -> int:
    """The size of ``path`` in bytes; InputError when it is not a regular file (:func:`check_regular`), is over
    :func:`max_input_bytes`, or cannot be read."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise InputError(path, f"cannot read {what}: {e.strerror or e}") from None
    check_regular(path, st, what)
    size = st.st_size
    limit = max_input_bytes()
    if size > limit:
        raise InputError(
            path,
            f"{what} is {format_bytes(size)}; kfusd reads files up to {format_bytes(limit)} "
            "(set KFUSD_MAX_INPUT_BYTES to change the limit)",
        )
    return size


def check_joint_paths(
    path: str | os.PathLike[str],
    leaf_chars: list[int],
    parents: list[int],
    source_bytes: int,
    what: str,
    prefix: str = "",
) -> None:
    """InputError naming ``path`` when the joints' full paths (UsdSkel's joint names: each joint's ``leaf_chars``
    plus its parent's path and a ``/``; parents before children, -1 for a root) add up to more than
    :data:`JOINT_PATH_CHARS_PER_BYTE` per byte of the ``source_bytes`` long file plus :data:`JOINT_PATH_CHARS_FREE`
    (the sum is quadratic in a chain's depth, so a small file could make a huge USD output); then
    :func:`check_memory` for 8 bytes a character (``what``: whose paths, for the message). ``prefix`` starts the
    message (``"cannot write it as USD: "``). Linear in the joints."""
    length = [0] * len(parents)
    depth = [0] * len(parents)
    total = 0
    for j, parent in enumerate(parents):
        length[j] = leaf_chars[j] + (length[parent] + 1 if parent >= 0 else 0)
        depth[j] = depth[parent] + 1 if parent >= 0 else 1
        total += length[j]
    allowed = JOINT_PATH_CHARS_PER_BYTE * int(source_bytes) + JOINT_PATH_CHARS_FREE
    if total > allowed:
        raise InputError(
            path,
            f"{prefix}the joints' full paths (how USD names joints) add up to {total} characters, more than "
            f"{JOINT_PATH_CHARS_PER_BYTE} per byte of this file ({allowed}): the hierarchy is {max(depth)} joints "
            "deep",
        )
    check_memory(path, 8 * total, what)


def check_memory(path: str | os.PathLike[str] | None, needed_bytes: float, what: str) -> None:
    """InputError when ``what`` (e.g. "reading this 120 MiB BVH") needs more than :func:`memory_budget`."""
    budget = memory_budget()
    if budget is not None and needed_bytes > budget:
        raise InputError(
            path,
            f"{what} needs about {format_bytes(needed_bytes)} of memory but only {format_bytes(budget)} is "
            "available to kfusd (free memory, or set KFUSD_MAX_MEMORY)",
        )


def check_count(
    path: str | os.PathLike[str] | None, count: int, what: str, bytes_per_element: int = 8, limit: int = MAX_ELEMENTS
) -> None:
    """InputError when a claimed element ``count`` is over ``limit`` or its arrays (``bytes_per_element`` each,
    all copies included) would not fit the memory budget."""
    if count > limit:
        raise InputError(path, f"{what}: {count} elements is over kfusd's limit of {limit}")
    check_memory(path, count * bytes_per_element, f"{what} ({count} elements)")


def read_regular_file(
    path: str | os.PathLike[str], what: str = "file", length: int | None = None, *, at_most: int | None = None
) -> bytes:
    """The bytes of a regular file: all of them, the first ``length`` (InputError when the file is shorter) or at
    most ``at_most`` (a header).

    Checked like :func:`check_file_size`, and once more on the open descriptor: the file is opened with
    ``O_NONBLOCK`` (a FIFO swapped in after the check does not block the open) and ``fstat`` must still say
    regular file. Reads only ``length`` bytes, so a 2 GB file behind a 1.8 KB ``byteLength`` costs 1.8 KB."""
    check_file_size(path, what)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as e:
        raise InputError(path, f"cannot read {what}: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        check_regular(path, st, what)
        if st.st_size > max_input_bytes():
            check_file_size(path, what)  # the file grew after the first check: the same refusal
        wanted = st.st_size if length is None else length
        if at_most is not None:
            wanted = min(wanted, at_most)
        if length is not None and st.st_size < length:
            raise InputError(path, f"{what} has {st.st_size} bytes but {length} are declared")
        with io.FileIO(fd, "r", closefd=False) as f:
            data = f.read(wanted) or b""  # one allocation of ``wanted`` bytes, no copy
            while len(data) < wanted:  # a short read (rare on regular files)
                more = f.read(wanted - len(data))
                if not more:
                    break
                data += more
    except OSError as e:
        raise InputError(path, f"cannot read {what}: {e.strerror or e}") from None
    finally:
        os.close(fd)
    if length is not None and len(data) < length:
        raise InputError(path, f"{what} has {len(data)} bytes but {length} are declared (it shrank while read)")
    return data


def reduction_memory(clips: list) -> int:
    """Bytes the reduction of ``clips`` (:class:`kfusd.model.Clip`) needs at least: per track
    :data:`REDUCTION_BYTES_PER_TRACK`, plus :data:`REDUCTION_BYTES_PER_SAMPLE_COMPONENT` per component at each
    sample time of its clip. Linear in tracks; a lower estimate (the chain bound's depth^2/2 entries and a mesh
    bound's vertices come on top)."""
    total = 0
    for clip in clips:
        components = sum(t.components for t in clip.tracks)
        samples = len(clip.sample_times()) if clip.tracks else 0
        total += (
            len(clip.tracks) * REDUCTION_BYTES_PER_TRACK + samples * components * REDUCTION_BYTES_PER_SAMPLE_COMPONENT
        )
    return total


def check_reduction_memory(path: str | os.PathLike[str] | None, clips: list) -> None:
    """InputError when reducing ``clips`` needs more than :func:`memory_budget` (:func:`reduction_memory`):
    before the core allocates anything (20,000 channels on one 30-key sampler, a 2.4 MB glb, peak at 910 MB;
    200,000 in a 25 MB glb went past 2.3 GB)."""
    tracks = sum(len(c.tracks) for c in clips)
    check_memory(path, reduction_memory(clips), f"reducing these {tracks} tracks")
