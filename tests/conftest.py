"""Suite-wide settings for running in parallel (pytest-xdist, ``make test`` runs ``-n 2 --dist loadgroup``).

Every test is parallel-safe on its own: routers on ``free_port()``, files under ``tmp_path``, network
namespaces named after the worker's pid, run registries and config folders per test. The group below
only keeps the heaviest system tests from overlapping each other: with ``--dist loadgroup`` the tests
of one ``xdist_group`` run on one worker, one after another, while the other worker takes the rest.
Without xdist (``-n 0`` or no ``-n``) the marker does nothing.
"""

from __future__ import annotations

import pytest

#: two-host deployments in network namespaces (fixture ``pair`` of test_deploy / test_deploy_shutdown):
#: nine Python processes and two routers each; two at once would only share the same two cores
NETNS_FIXTURES = {"pair"}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if NETNS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group("netns"))
