"""Fixtures of the hardware tests."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.hardware.test_gui_page import ARGS, CHROMIUM


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Debian chromium driven by Playwright, one per test module."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        yield b
        b.close()
