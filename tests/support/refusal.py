"""A scenario setting refused at load: one line that names the field."""

import pytest

from drake_skin.errors import ConfigError
from drake_skin.scenario import load_scenario


def assert_refused(overrides: str, message: str, scenario: str | None = None) -> str:
    """``load_scenario(scenario, overrides=overrides)`` raises a one-line ConfigError
    holding ``message``; returns the error's text."""
    with pytest.raises(ConfigError) as error:
        load_scenario(scenario, overrides=overrides)
    text = str(error.value)
    assert message in text and "\n" not in text, text
    return text
