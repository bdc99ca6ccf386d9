"""What sockets a process holds, read from /proc (the network audits of the distributed and
deployment tests)."""

from __future__ import annotations

from pathlib import Path


def _address(hexaddr: str) -> str:
    """A /proc/net address ``HEXIP:HEXPORT`` as dotted IPv4 (``ipv6:<hex>`` otherwise)."""
    ip = hexaddr.split(":")[0]
    return ".".join(str(int(ip[i:i + 2], 16)) for i in (6, 4, 2, 0)) if len(ip) == 8 else "ipv6:" + ip


def _inodes(pid: int) -> set[str]:
    """The socket inodes among ``pid``'s open files."""
    out = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().as_posix()
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(target[8:-1])
    return out


def sockets(pid: int) -> tuple[set[str], int]:
    """(remote/local IPv4 addresses of the TCP sockets of ``pid``, count of its UDP sockets)."""
    inodes = _inodes(pid)
    addrs, udp = set(), 0
    for table in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] not in inodes:
                continue
            if table.startswith("udp"):
                udp += 1
                continue
            addrs |= {_address(f[1]), _address(f[2])}
    return addrs, udp


def descendants(pid: int) -> list[int]:
    """``pid`` and every process below it."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


def listening(pid: int) -> set[str]:
    """Local IPv4 addresses (``ipv6:...`` otherwise) of the TCP sockets of ``pid`` in LISTEN state."""
    inodes = _inodes(pid)
    out = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes and f[3] == "0A":
                out.add(_address(f[1]))
    return out
