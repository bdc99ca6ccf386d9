"""``catavs deploy``, ``catavs certs``: a deployment across a robot and a base station."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from catavs.cli.output import stdout
from catavs.errors import CatavsError

__all__ = ["certs_app", "deploy"]

certs_app = typer.Typer(help="Certificates and passwords of a deployment's link.", no_args_is_help=True)


def _event_printer():
    from catavs.cli.launch import _event_printer as printer

    return printer()


def _console():
    import time

    t0 = time.monotonic()
    return lambda line: typer.echo(f"[{time.monotonic() - t0:7.2f} s] {line}", err=True)


def deploy(
    target: str = typer.Argument(..., help="MANIFEST to deploy, or 'check' followed by MANIFEST."),
    manifest: Path = typer.Argument(None, help="With 'check': the manifest to validate."),
    host: str = typer.Option(None, "--host", help="robot or base: the part of the deployment to start here."),
    run_dir: Path = typer.Option(None, "--run-dir", help="State, client configs, logs and recordings "
                                 "(default: runs/<manifest name>-<host>)."),
    until_end: bool = typer.Option(False, "--until-end", help="Stop when the simulator's run ends."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print each host's launch and Zenoh configs, start nothing."),
    allow_plain: bool = typer.Option(False, "--allow-plain", hidden=True,
                                     help="Accept link.tls: false (catavs bench faults' TLS-cost runs)."),
) -> None:
    """Start one host's part of a deployment (its router and services, supervised), or check a manifest.

    Examples: catavs deploy check catavs/deploy/examples/arm-two-hosts.yaml;
    catavs deploy catavs/deploy/examples/arm-two-hosts.yaml --host robot --until-end
    """
    from catavs.deploy.host import deploy_host, plan_host
    from catavs.deploy.manifest import HOSTS, check_manifest, load_manifest
    from catavs.services import REGISTRY

    if target == "check":
        if manifest is None:
            raise CatavsError("deploy check: give the manifest: catavs deploy check MANIFEST")
        m, base = load_manifest(manifest)
        problems = check_manifest(m, base, REGISTRY)
        for p in problems:
            typer.echo(f"  - {p}", err=True)
        if problems:
            raise CatavsError(f"{manifest}: {len(problems)} problem(s) (listed above)")
        typer.echo(f"{manifest}: ok ({len(m.entries())} services on 2 hosts, {len(m.link.topics)} key expressions "
                   "cross the link)")
        return
    if manifest is not None:
        raise CatavsError(f"deploy: unexpected argument {str(manifest)!r} (catavs deploy MANIFEST --host robot|base)")
    m, base = load_manifest(target)
    hosts = list(HOSTS) if dry_run and host is None else [host]
    if hosts[0] not in HOSTS:
        raise CatavsError(f"--host {host!r}: use robot or base")
    if dry_run:
        problems = check_manifest(m, base, REGISTRY, allow_plain=allow_plain)
        if problems:
            raise CatavsError(f"{target}: {problems[0]} (catavs deploy check lists every problem)")
        for h in hosts:
            rd = run_dir or Path("runs") / f"{m.name}-{h}"
            if m.ros2_robot and h == "robot":  # catavs runs nothing there: the config of its rmw_zenohd
                from catavs.deploy.zenoh_configs import rmw_zenohd_config

                stdout.print_json(json.dumps({"host": h, "kind": "ros2", "rmw_zenohd_config": rmw_zenohd_config(m)}))
                continue
            stdout.print_json(json.dumps(plan_host(m, base, h, rd, REGISTRY).redacted()))
        return
    from catavs.runtime.launch import Shutdown, shutdown_signals

    rd = run_dir or Path("runs") / f"{m.name}-{host}"
    try:
        with shutdown_signals():
            if until_end:
                run = deploy_host(m, base, host, rd, REGISTRY, until_end=True, on_event=_event_printer(),
                                  allow_plain=allow_plain, console=_console())
                typer.echo(f"run ended: {run.end.status}" if run.end else "run did not end", err=True)
                raise typer.Exit(0 if run.end is not None and run.end.converged else 1)
            typer.echo(f"deploying the {host} of {m.name}; Ctrl-C stops it", err=True)
            deploy_host(m, base, host, rd, REGISTRY, on_event=_event_printer(), allow_plain=allow_plain,
                        console=_console())
    except Shutdown as sig:
        typer.echo(f"stopped on {sig} (robot first, then every service)", err=True)


@certs_app.command("make")
def make(
    manifest: Path = typer.Argument(..., help="The deployment manifest (its hosts and link.certs)."),
    out: Path = typer.Option(None, "--out", "-o", help="Folder to write (default: link.certs if absolute, "
                             "else ~/.config/catavs/certs/<manifest name>)."),
    days: int = typer.Option(365, "--days", min=1, help="Validity of the certificates."),
    force: bool = typer.Option(False, "--force", help="Write inside a git work tree all the same."),
) -> None:
    """Make the link's CA, one certificate per host and a password per session.

    They go to a folder outside the source tree (the CA's private key is a secret): --out DIR, an
    absolute link.certs, or the per-user ~/.config/catavs/certs/<name>, where `catavs deploy` finds
    them. A folder inside a git work tree is refused unless --force.

    Example: catavs certs make catavs/deploy/examples/arm-two-hosts.yaml
    """
    from catavs.deploy.certs import git_work_tree, make_certs, user_cert_dir
    from catavs.deploy.manifest import load_manifest
    from catavs.deploy.users import make_users

    m, base = load_manifest(manifest)
    given = Path(m.link.certs).expanduser()
    target = out.expanduser() if out is not None else given if given.is_absolute() else user_cert_dir(m.name)
    tree = git_work_tree(target)
    if tree is not None and not force:
        raise CatavsError(f"{target}: inside the git work tree {tree}; secrets (the CA's private key, passwords) "
                          "do not belong in a source tree: give --out DIR elsewhere, or --force")
    if out is not None and not given.is_absolute() and target.resolve() != (base / given).resolve():
        typer.echo(f"note: catavs deploy looks in {base / given} then {user_cert_dir(m.name)}; set link.certs: "
                   f"{target.resolve()} in the manifest to use {target}", err=True)
    files = make_certs(target, {h: s.address for h, s in m.hosts.items()}, days=days) + make_users(target, m)
    typer.echo(f"{target}: {len(files)} files ({', '.join(p.name for p in files)}); give each host only ca.pem and "
               "its own <host>.pem, <host>.key, <host>-users.txt, <host>-sessions.yaml; keep ca.key off both")
