"""Two Unix users claim ROS domains in one lock directory: no traceback, and never one domain for both.

A second account is made with ``useradd`` for the module and removed after it.  Its processes
run the checkout's ``claim_domain`` through ``setpriv``; the interpreter here lives under
``/root`` (mode 0700), so they get ``CAP_DAC_READ_SEARCH`` (reading and path lookup) and nothing
else: creating and writing files stays as that user may.
"""

from __future__ import annotations

import fcntl
import json
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from delay_control.ros_env import DOMAIN_RANGE

ROOT = Path(__file__).resolve().parents[1]
USER = f'dcshare{os.getpid() % 100000}'

# claims up to argv[1] domains (0: every one it can), prints them and the error, then holds them until stdin closes
CLAIMER = '''
import json, sys
from delay_control.ros_env import DomainError, claim_domain
want = int(sys.argv[1]) or 1000
got, error = [], None
while len(got) < want:
    try:
        got.append(claim_domain())
    except DomainError as err:
        error = str(err)
        break
print(json.dumps({'claimed': got, 'error': error}), flush=True)
sys.stdin.read()
'''

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or not shutil.which('useradd') or not shutil.which('setpriv'),
                                reason='needs root, useradd and setpriv to act as a second user')


@pytest.fixture(scope='module')
def other_user() -> Iterator[pwd.struct_passwd]:
    subprocess.run(['useradd', '--no-create-home', '--shell', '/usr/sbin/nologin', USER], check=True)
    user = pwd.getpwnam(USER)
    try:
        yield user
    finally:
        subprocess.run(['userdel', USER], check=False)
        for path in Path('/dev/shm').iterdir():  # e.g. lttng-ust-wait-6-<uid>, which its interpreter made
            if path.is_file() and path.stat().st_uid == user.pw_uid:
                path.unlink()


@pytest.fixture
def base() -> Iterator[Path]:
    """A fresh directory both users reach and write to, as /tmp (pytest's tmp_path is 0700, root's own)."""
    path = Path(tempfile.mkdtemp(prefix='dc-users-', dir='/tmp'))
    path.chmod(0o1777)
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


class Claimer:
    """One process (root's, or the other user's) that claims domains in ``base`` and holds them."""

    def __init__(self, base: Path, count: int, user: pwd.struct_passwd | None = None) -> None:
        prefix = [] if user is None else [
            'setpriv', f'--reuid={user.pw_uid}', f'--regid={user.pw_gid}', '--clear-groups',
            '--inh-caps=+dac_read_search', '--ambient-caps=+dac_read_search']
        env = dict(os.environ, PYTHONPATH=str(ROOT), DELAY_CONTROL_LOCK_DIR=str(base))
        self.proc = subprocess.Popen([*prefix, sys.executable, '-c', CLAIMER, str(count)], cwd=base, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        line = self.proc.stdout.readline()
        if not line:
            self.end()
            raise AssertionError(f'claimer printed nothing: {self.proc.stderr.read().decode()}')
        got = json.loads(line)
        self.claimed: list[int] = got['claimed']
        self.error: str | None = got['error']

    def end(self) -> str:
        """Let it go (closing its stdin), by pid if it does not; what it wrote on stderr."""
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return self.proc.stderr.read().decode()


@pytest.fixture
def claimers() -> Iterator[list[Claimer]]:
    started: list[Claimer] = []
    try:
        yield started
    finally:
        for c in started:
            c.end()


def _lock_dir(base: Path) -> Path:
    return base / 'delay_control-domains'


@pytest.mark.parametrize('first', ['root', 'other'])
def test_two_users_claim_every_domain_between_them_and_never_one_twice(other_user, base, claimers, first) -> None:
    """Whoever made the directory, the other claims what is left: 101 domains, each held once."""
    users = {'root': None, 'other': other_user}
    second = 'other' if first == 'root' else 'root'
    claimers.append(Claimer(base, 1, users[first]))
    held = claimers[0].claimed
    assert len(held) == 1, claimers[0].error
    claimers.append(Claimer(base, 0, users[second]))
    rest = claimers[1].claimed
    assert held[0] not in rest
    assert sorted(held + rest) == list(DOMAIN_RANGE)  # every file the first user made was claimable too
    assert claimers[1].error.startswith('no free ROS domain ID')
    info = _lock_dir(base).stat()
    assert info.st_mode & 0o7777 == 0o1777
    assert {(p.stat().st_mode & 0o777) for p in _lock_dir(base).iterdir()} == {0o666}
    for c in claimers:
        assert 'Traceback' not in c.end()


def test_in_an_old_root_made_directory_the_other_user_claims_what_exists_then_is_told_the_fix(other_user, base,
                                                                                            claimers) -> None:
    """Root's 0755 directory with 0644 files, as an older version left it; the test process holds 5."""
    locks = _lock_dir(base)
    locks.mkdir()
    locks.chmod(0o755)
    for dom in (5, 6, 7):
        (locks / f'{dom}.lock').write_bytes(b'')
        (locks / f'{dom}.lock').chmod(0o644)
    with open(locks / '5.lock', 'rb') as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        claimers.append(Claimer(base, 0, other_user))
        got = claimers[0]
        assert sorted(got.claimed) == [6, 7]  # the existing free files, opened read-only: flock needs no write
        assert got.error is not None and f'chmod 1777 {locks}' in got.error, got.error
        claimers.append(Claimer(base, 1, None))  # root, beside it: none of those, and it fixes its directory
        assert claimers[1].claimed and claimers[1].claimed[0] not in (5, 6, 7)
        assert locks.stat().st_mode & 0o7777 == 0o1777
        claimers.append(Claimer(base, 0, other_user))  # now the other user gets every domain left
        assert sorted(claimers[2].claimed) == sorted(set(DOMAIN_RANGE) - {5, 6, 7, claimers[1].claimed[0]})
    for c in claimers:
        assert 'Traceback' not in c.end()
