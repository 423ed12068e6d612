"""Loopback ports for servers about to start, and who holds a port now.

:func:`free_port` asks the system for a port free now. It cannot reserve it: between its
answer and the server's bind, another process (another test worker, a server of another test)
may be handed the same port and bind it first. So a launcher asks :func:`port_holder` whether the
listener on the port is its own child's, not just whether something answers there: a probe of a
server that lost that race is answered by the winner. On Linux the answer comes from
``/proc/net/tcp`` (the listening sockets of this network namespace and their inodes) and
``/proc/<pid>/fd`` (the sockets a process holds) of the child and its descendants (nginx's
workers, the oracle behind ``unshare --fork``). Elsewhere nothing can be told apart, and
:func:`port_holder` trusts the probe.

The standard library only: the trainer, the fakes and the benchmarks share it.
"""

from __future__ import annotations

import enum
import os
import socket
import threading
from pathlib import Path

__all__ = ["Holder", "free_port", "listening_inodes", "port_holder", "process_tree"]

_HANDED_OUT: set[int] = set()  # ports this process has given its servers
_HANDED_OUT_LOCK = threading.Lock()

_PROC = Path("/proc")
_TCP_TABLES = (_PROC / "net" / "tcp", _PROC / "net" / "tcp6")
_LISTEN = "0A"  # the kernel's TCP_LISTEN, as /proc/net/tcp writes a socket's state


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (the system's pick), for a server about to start; never
    one this process has handed out before. Servers started side by side (a pool's threads)
    could otherwise get the same port, released by the first before its server bound it. Other
    processes may still be handed it: a launcher checks that the listener it reaches is its
    own (:func:`port_holder`) and starts again on a fresh port when it is not."""
    with _HANDED_OUT_LOCK:
        while True:
            with socket.socket() as s:
                s.bind((host, 0))
                port = int(s.getsockname()[1])
            if port not in _HANDED_OUT:
                _HANDED_OUT.add(port)
                return port


class Holder(enum.Enum):
    """Who listens on a port: nobody, the process asked about (or a descendant), another
    process, or, without ``/proc``, unknown."""

    NOBODY = "nobody"
    OURS = "ours"
    FOREIGN = "foreign"
    UNKNOWN = "unknown"


def listening_inodes(port: int) -> set[int] | None:
    """The inodes of the TCP sockets listening on ``port`` (any address, IPv4 or IPv6) in this
    network namespace; None where ``/proc/net/tcp`` cannot be read (not Linux)."""
    found: set[int] = set()
    read_any = False
    for table in _TCP_TABLES:
        try:
            lines = table.read_text().splitlines()[1:]
        except OSError:
            continue
        read_any = True
        for line in lines:
            fields = line.split()
            # sl local_address rem_address st tx:rx tr:when retrnsmt uid timeout inode ...
            if len(fields) < 10 or fields[3] != _LISTEN:
                continue
            if int(fields[1].rsplit(":", 1)[1], 16) == port:
                found.add(int(fields[9]))
    return found if read_any else None


def process_tree(pid: int) -> list[int]:
    """``pid`` and its living descendants (from each process's parent in ``/proc/*/stat``)."""
    children: dict[int, list[int]] = {}
    try:
        entries = [e for e in os.listdir(_PROC) if e.isdigit()]
    except OSError:
        return [pid]
    for entry in entries:
        try:
            stat = (_PROC / entry / "stat").read_text()
        except OSError:  # ended meanwhile
            continue
        # "pid (comm) state ppid ...": comm may hold spaces and parentheses.
        parent = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(parent, []).append(int(entry))
    tree, todo = [], [pid]
    while todo:
        current = todo.pop()
        tree.append(current)
        todo.extend(children.get(current, ()))
    return tree


def _sockets(pid: int) -> set[int]:
    """The inodes of the sockets ``pid`` holds open (none when it has ended)."""
    found: set[int] = set()
    folder = _PROC / str(pid) / "fd"
    try:
        fds = os.listdir(folder)
    except OSError:
        return found
    for fd in fds:
        try:
            target = os.readlink(folder / fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            found.add(int(target[8:-1]))
    return found


def port_holder(pid: int, port: int) -> Holder:
    """Whether the socket listening on ``port`` now is held by ``pid`` or one of its
    descendants (:attr:`Holder.OURS`), by another process only (:attr:`Holder.FOREIGN`), or
    nobody listens there (:attr:`Holder.NOBODY`); :attr:`Holder.UNKNOWN` without ``/proc``."""
    inodes = listening_inodes(port)
    if inodes is None:
        return Holder.UNKNOWN
    if not inodes:
        return Holder.NOBODY
    for member in process_tree(pid):
        if _sockets(member) & inodes:
            return Holder.OURS
    return Holder.FOREIGN
