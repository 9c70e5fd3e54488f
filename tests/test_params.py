"""DroTrack parameters: presets, validation naming the bad value, JSON round trip, overrides."""

from __future__ import annotations

import json

import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.params import (
    CNNParams,
    CornerParams,
    DroTrackParams,
    FCMParams,
    RecoveryParams,
    ScalingParams,
    preset,
    preset_names,
)


def test_every_preset_name_builds_the_right_stages() -> None:
    names = preset_names()
    assert len(names) == 15 and len(set(names)) == 15
    for name in names:
        p = preset(name)
        variant = name.removeprefix("paper-").split("-")[0]
        assert p.name == name
        assert p.fcm.enabled == (variant in ("fcm", "full"))
        assert p.scaling.enabled == (variant in ("angular", "full"))
        assert p.correction.enabled == ("-norc" not in name)
        assert p.half_size == name.endswith("-hs")
        assert p.scale == (0.5 if p.half_size else 1.0)


def test_paper_presets_turn_every_departure_off() -> None:
    for v in ("angular", "fcm", "full"):
        ours, paper = preset(v), preset(f"paper-{v}")
        assert (paper.fcm.enabled, paper.scaling.enabled) == (ours.fcm.enabled, ours.scaling.enabled)
        assert ours.refine.enabled and ours.confidence.keep_uncertain and ours.recovery.enabled and ours.flow.velocity_rate > 0
        assert not paper.refine.enabled and not paper.confidence.keep_uncertain and not paper.recovery.enabled
        assert not paper.recovery.cnn
        assert paper.flow.velocity_rate == 0 and paper.flow.grid == 0 and paper.scaling.point_weight == 0
        assert paper.fcm.run_every == 5 and paper.fcm.run_below_confidence == 0


@pytest.mark.parametrize("bad", ["", "angualr", "full-hs-norc", "hs", "angular-", 3])
def test_unknown_preset_lists_the_valid_names(bad: object) -> None:
    with pytest.raises(InputError) as e:
        preset(bad)  # type: ignore[arg-type]
    assert "angular-norc-hs" in str(e.value) and "valid" in str(e.value)


def test_paper_defaults() -> None:
    p = DroTrackParams()
    assert (p.corners.alpha, p.corners.beta) == (0.5, 0.5)
    assert (p.fcm.clusters, p.fcm.m, p.fcm.lam, p.fcm.p, p.fcm.q, p.fcm.window) == (5, 2.0, 0.5, 1.0, 2.0, 5)


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda: CornerParams(alpha=1.5), "corners.alpha=1.5"),
        (lambda: CornerParams(n_points=0), "corners.n_points=0"),
        (lambda: FCMParams(m=1.0), "fcm.m=1.0"),
        (lambda: FCMParams(window=4), "fcm.window=4"),
        (lambda: FCMParams(clusters=1), "fcm.clusters=1"),
        (lambda: FCMParams(lam=float("nan")), "fcm.lam=nan"),
        (lambda: ScalingParams(max_step=2.0), "scaling.max_step=2.0"),
        (lambda: ScalingParams(enabled="yes"), "scaling.enabled='yes'"),  # type: ignore[arg-type]
        (lambda: CornerParams(n_points=True), "corners.n_points=True"),  # bool is not an int here
        (lambda: CNNParams(backbone="vgg16", layer="stage5"), "cnn.layer='stage5': must be a layer of vgg16"),
        (lambda: CNNParams(backbone="resnet"), "cnn.backbone='resnet'"),
        (lambda: RecoveryParams(cnn_layer="stage2"), "recovery.cnn_layer='stage2'"),
        (lambda: RecoveryParams(cnn_every=0), "recovery.cnn_every=0"),
    ],
)
def test_validation_names_the_bad_value(make, needle: str) -> None:
    with pytest.raises(InputError) as e:
        make()
    assert needle in str(e.value)


def test_json_round_trip_of_every_preset() -> None:
    for name in preset_names():
        p = preset(name)
        q = DroTrackParams.from_json(json.dumps(p.to_dict()))
        assert q == p


def test_partial_override_keeps_the_base() -> None:
    base = preset("angular-hs")
    p = DroTrackParams.from_dict({"fcm": {"clusters": 3}, "corners": {"alpha": 0.7}}, base=base)
    assert p.fcm.clusters == 3 and p.corners.alpha == 0.7
    assert p.half_size and p.name == "angular-hs" and p.flow == base.flow
    # JSON writes 2 for 2.0 and 3.0 for 3: both are accepted for the declared type.
    q = DroTrackParams.from_json('{"fcm": {"m": 3, "clusters": 4.0}}')
    assert q.fcm.m == 3.0 and isinstance(q.fcm.m, float) and q.fcm.clusters == 4 and isinstance(q.fcm.clusters, int)


@pytest.mark.parametrize(
    "text, needle",
    [
        ('{"fcm": {"clusterz": 3}}', "unknown parameter fcm.clusterz"),
        ('{"nope": 1}', "unknown parameter nope"),
        ('{"fcm": 3}', "parameter fcm: expected an object"),
        ('{"fcm": {"clusters": "five"}}', "fcm.clusters='five'"),
        ('{"fcm": {"clusters": 2.5}}', "fcm.clusters=2.5"),
        ("[1, 2]", "expected a JSON object"),
        ("{not json", "not valid JSON"),
    ],
)
def test_bad_overrides_are_one_line_errors(text: str, needle: str) -> None:
    with pytest.raises(InputError) as e:
        DroTrackParams.from_json(text, where="p.json")
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_params_are_frozen() -> None:
    p = preset("full")
    with pytest.raises(Exception):
        p.fcm.clusters = 3  # type: ignore[misc]
