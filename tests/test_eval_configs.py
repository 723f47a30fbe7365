"""The settings checks of the recognizer's and the motion-text evaluator's configs."""

from __future__ import annotations

import pytest

from hoisynth.errors import TrainingConfigError
from hoisynth.eval.motion_text import MotionTextConfig
from hoisynth.eval.recognition import RecognizerConfig


@pytest.mark.parametrize(
    ("config", "message"),
    [
        (RecognizerConfig(layers=0), "layers must be a positive integer, got 0"),
        (RecognizerConfig(epochs=True), "epochs must be a positive integer, got True"),
        (
            RecognizerConfig(dropout=1.0),
            "recognizer setting dropout=1.0 is out of range; see RecognizerConfig's docstring",
        ),
        (MotionTextConfig(texts_per_level=0), "texts_per_level must be a positive integer"),
        (MotionTextConfig(batch_size=1), "batch_size must be an integer >= 2, got 1"),
        (
            MotionTextConfig(temperature=0.0),
            "evaluator setting temperature=0.0 is out of range; see MotionTextConfig's docstring",
        ),
    ],
)
def test_a_bad_setting_is_named(config: RecognizerConfig | MotionTextConfig, message: str) -> None:
    with pytest.raises(TrainingConfigError, match=message.replace("(", r"\(")):
        config.validate()


def test_the_defaults_pass() -> None:
    RecognizerConfig().validate()
    MotionTextConfig().validate()
