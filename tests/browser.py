"""A headless Chromium for scripted visits of the teaching page (the tests, benchmarks/human_loop.py), driven by
Playwright."""

from typing import Any

#: The flags of a headless Chromium on a machine without a display or network (as root, in a container)
HEADLESS_CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def launch_chromium(playwright: Any, executable_path: str = "/usr/bin/chromium") -> Any:
    """
    A headless Chromium browser (Playwright's ``Browser``), from an installed Chromium (Debian's ``chromium``
    package by default: Playwright's own browser download is not needed).

    :param playwright: the object ``playwright.sync_api.sync_playwright()`` gives
    :param executable_path: the Chromium executable
    """
    return playwright.chromium.launch(executable_path=executable_path, args=list(HEADLESS_CHROMIUM_ARGS))
