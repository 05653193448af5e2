import os

import numpy as np
import pytest
import torch as th

import sb3_policy_shaping  # noqa: F401  (registers DiscreteSparseReacher-v0)

th.set_num_threads(1)


def first_action_teacher(observations, actions):
    """A toy teacher for any environment: action 0 is the optimal one."""
    return (np.asarray(actions) == 0).astype(np.float32)


@pytest.fixture(scope="session")
def reacher_oracle():
    from sb3_policy_shaping.teachers import load_reacher_oracle

    return load_reacher_oracle()


@pytest.fixture(scope="module")
def browser():
    """Debian's Chromium driven by Playwright (the browser tests of the teaching page)."""
    from playwright.sync_api import sync_playwright

    from .browser import launch_chromium

    with sync_playwright() as playwright:
        browser = launch_chromium(playwright, os.environ.get("SB3PS_CHROMIUM", "/usr/bin/chromium"))
        yield browser
        browser.close()


@pytest.fixture
def page(browser):
    """A fresh page of ``browser`` (1280 x 800); a JavaScript error on it fails the test."""
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    yield page
    context.close()
    assert not errors, errors


def cli_error(capsys, argv: list[str]) -> str:
    """The one line a command prints on bad input (exit status 2, nothing else printed), as SB3's own CLI tools do."""
    from sb3_policy_shaping.cli import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    printed = capsys.readouterr()
    assert exit_info.value.code == 2, (exit_info.value.code, printed)
    assert printed.out == "" and len(printed.err.strip().splitlines()) == 1, printed
    return printed.err
