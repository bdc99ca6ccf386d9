"""What sockets a process holds, read from /proc (the network audits of the distributed and
deployment tests)."""

from __future__ import annotations

from pathlib import Path


def sockets(pid: int) -> tuple[set[str], int]:
    """(remote/local IPv4 addresses of the TCP sockets of ``pid``, count of its UDP sockets)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().as_posix()
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    addrs, udp = set(), 0
    for table in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] not in inodes:
                continue
            if table.startswith("udp"):
                udp += 1
                continue
            for hexaddr in (f[1], f[2]):
                ip = hexaddr.split(":")[0]
                if len(ip) == 8:
                    addrs.add(".".join(str(int(ip[i:i + 2], 16)) for i in (6, 4, 2, 0)))
                else:
                    addrs.add("ipv6:" + ip)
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
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().as_posix()
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes and f[3] == "0A":
                ip = f[1].split(":")[0]
                out.add(".".join(str(int(ip[i:i + 2], 16)) for i in (6, 4, 2, 0)) if len(ip) == 8 else "ipv6:" + ip)
    return out
