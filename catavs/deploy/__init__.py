"""Deployments across a robot and a base station: the manifest, the link's certificates and
users, the routers' Zenoh configs (mutual TLS, passwords, access control), and one host's part
run under the supervisor (``catavs deploy``, ``catavs certs make``)."""
