"""The suite's order: tests marked ``slow`` first, then the other end-to-end ones, then the rest,
each group in collection order. With two xdist workers (`make test`) the long flights then start
at once instead of last, where one of them kept the run going minutes after the other worker had
run out of tests."""

from __future__ import annotations

import pytest


def _rank(item: pytest.Item) -> int:
    if item.get_closest_marker("slow") is not None:
        return 0
    return 1 if item.get_closest_marker("e2e") is not None else 2


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    items.sort(key=_rank)  # stable: collection order within each group
