"""ROS domain ids claimed with lock files, so that runs and test sessions never share one.

Each claim is an exclusive ``flock`` on ``<LOCK_DIR>/<id>.lock``, held for as long as the
claimant lives (the kernel releases it when the process ends, however it ends, so a crashed
run never leaks a domain). ``run`` claims from :data:`RUN_DOMAINS` and the test suite (its
``conftest.py``) from :data:`TEST_DOMAINS`, both through :func:`claim_domain` and the same lock
directory, so two ``run`` commands, a ``run`` and a test session, or two test sessions on one
host never put their nodes in one domain. Every pipeline the package starts also holds
``<id>.pipeline.lock`` (:func:`claim_pipeline`), also when the caller chose the id
(``ROS_DOMAIN_ID``): two ``run`` commands given one id are refused at once. ROS-free.
"""
from __future__ import annotations

import fcntl
import os
import random
import tempfile
from pathlib import Path
from typing import IO

MAX_DOMAIN_ID = 232
"""The highest id Fast DDS accepts (its port arithmetic overflows beyond it)."""
TEST_DOMAINS = range(30, 100)
"""The ids the test suite claims (conftest.py)."""
RUN_DOMAINS = range(100, 201)
"""The ids ``run`` claims when ``ROS_DOMAIN_ID`` is unset."""
BENCH_DOMAINS = range(201, 231)
"""The ids ``bench`` and the soak script claim when ``ROS_DOMAIN_ID`` is unset."""
LOCK_DIR = Path(tempfile.gettempdir()) / 'friction_control_domains'
"""Where the lock files live: one directory for every claimant on this host."""


class DomainError(RuntimeError):
    """No domain id could be claimed, or an id is out of range; the message says which."""


class DomainClaim:
    """A claimed domain id; held until :meth:`release` (or the process ends)."""

    def __init__(self, domain_id: int, *handles: IO[str]) -> None:
        self.domain_id = domain_id
        self._handles: list[IO[str]] = list(handles)

    def hold(self, handle: IO[str]) -> 'DomainClaim':
        """Hold ``handle``'s lock too, given back with the id."""
        self._handles.append(handle)
        return self

    def release(self) -> None:
        """Give the id back (idempotent)."""
        for handle in self._handles:
            handle.close()  # closing the file releases its flock
        self._handles = []

    def __enter__(self) -> 'DomainClaim':
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _lock(path: Path) -> IO[str] | None:
    """``path`` locked (exclusive ``flock``, this process's pid written in it), or None when
    another holds it."""
    handle = open(path, 'a+')  # 'w' would truncate a held one
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(f'{os.getpid()}\n')  # who holds it, for whoever looks
    handle.flush()
    return handle


def _holder(path: Path) -> str:
    """The pid written in a held lock file, or ``?``."""
    try:
        return path.read_text().strip() or '?'
    except OSError:
        return '?'


def claim_pipeline(domain_id: int, lock_dir: Path | None = None) -> IO[str]:
    """Lock ``<lock_dir>/<id>.pipeline.lock``: one pipeline that the package starts (``run``,
    ``bench``) per domain on this host, whoever chose the id (an exported ``ROS_DOMAIN_ID``
    too). A second one is refused here at once, before its collector listens (the graph
    told a second ``run`` of the first only as fast as discovery went, and once in fifteen
    suite runs not at all). Apart from :func:`claim_domain`'s locks, which a test session
    holds for the domain it gives its runs.

    :raises DomainError: naming the holder's pid when another pipeline holds the domain.
    """
    lock_dir = LOCK_DIR if lock_dir is None else lock_dir
    lock_dir.mkdir(parents=True, exist_ok=True)
    path = lock_dir / f'{domain_id}.pipeline.lock'
    handle = _lock(path)
    if handle is None:
        raise DomainError(f'ROS domain {domain_id}: another pipeline on this host (pid '
                          f'{_holder(path)}) is using it: another pipeline or a stranger '
                          f'shares this domain and would mix its samples and commands with '
                          f'those of this run; stop it or unset/change ROS_DOMAIN_ID')
    return handle


def check_domain_id(value: int | str, where: str = 'ROS_DOMAIN_ID') -> int:
    """``value`` as a domain id Fast DDS accepts (0..:data:`MAX_DOMAIN_ID`), or DomainError."""
    try:
        domain_id = int(value)
    except (TypeError, ValueError):
        raise DomainError(f'{where}: a domain id is an integer in 0..{MAX_DOMAIN_ID}, '
                          f'got {value!r}') from None
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise DomainError(f'{where}: {domain_id} is outside 0..{MAX_DOMAIN_ID} (Fast DDS '
                          f'refuses higher ids)')
    return domain_id


def claim_domain(ids: range, start: int = 0, lock_dir: Path | None = None) -> DomainClaim:
    """Lock the first id of ``ids`` nobody on this host holds, looking from ``ids[start %
    len(ids)]`` round the range; raise DomainError when every one is held.

    :param start: where to start looking, as an offset into ``ids`` (a caller going round the
        range claim by claim gets a domain back only after all others).
    :param lock_dir: where the lock files are; default :data:`LOCK_DIR`.
    """
    lock_dir = LOCK_DIR if lock_dir is None else lock_dir
    if not ids or ids[0] < 0 or ids[-1] > MAX_DOMAIN_ID:
        raise DomainError(f'domain ids {ids.start}..{ids.stop - 1}: not within '
                          f'0..{MAX_DOMAIN_ID}')
    lock_dir.mkdir(parents=True, exist_ok=True)
    for i in range(len(ids)):
        domain_id = ids[(start + i) % len(ids)]
        handle = _lock(lock_dir / f'{domain_id}.lock')
        if handle is not None:
            return DomainClaim(domain_id, handle)
    raise DomainError(f'no free ROS domain id in {ids.start}..{ids.stop - 1}: every one is '
                      f'locked in {lock_dir} by another run or test session')


def domain_for_run(ids: range, environ: dict[str, str] | None = None, *,
                   pipeline: bool = True) -> DomainClaim:
    """The domain a command's pipeline uses, claimed until the claim is released:
    ``ROS_DOMAIN_ID`` if the caller set one (checked), else one of ``ids`` claimed from a
    random place in the range; either way with its :func:`claim_pipeline` lock, so that no
    other pipeline the package starts on this host uses it meanwhile. Raises DomainError
    with the reason.

    :param environ: where ``ROS_DOMAIN_ID`` is looked up; default ``os.environ``.
    :param pipeline: whether to take the pipeline lock (``bench`` does not: its main job is a
        ``run`` of its own, which takes it).
    """
    env = os.environ if environ is None else environ
    if 'ROS_DOMAIN_ID' in env:
        domain_id = check_domain_id(env['ROS_DOMAIN_ID'])
        return DomainClaim(domain_id, *([claim_pipeline(domain_id)] if pipeline else []))
    claim = claim_domain(ids, start=random.randrange(len(ids)))
    if not pipeline:
        return claim
    try:
        return claim.hold(claim_pipeline(claim.domain_id))
    except DomainError:
        claim.release()
        raise
