"""Contracts of trackenv.config_io: YAML into frozen dataclasses, errors naming file and key."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from trackenv.config_io import from_dict, load_config, save_config


@dataclass(frozen=True)
class Inner:
    gate: float = 2.0
    sizes: tuple[int, ...] = (64, 64)
    span: tuple[float, int] = (1.0, 2)

    def __post_init__(self):
        if self.gate <= 0:
            raise ValueError(f"gate must be > 0, got {self.gate}")


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    epochs: int = 3
    lr: float = 1e-3
    inner: Inner = field(default_factory=Inner)
    policy: str | None = None


def test_round_trip(tmp_path):
    cfg = Outer(name="y", epochs=5, lr=0.5, inner=Inner(gate=4.0, sizes=(8,)), policy="a.pt")
    path = tmp_path / "c.yaml"
    save_config(path, cfg)
    assert load_config(path, Outer) == cfg


def test_int_accepted_as_float_and_defaults_kept():
    cfg = from_dict(Outer, {"lr": 1, "inner": {"gate": 3}})
    assert cfg.lr == 1.0 and isinstance(cfg.lr, float)
    assert cfg.inner == Inner(gate=3.0)
    assert cfg.epochs == 3


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("epochz: 3\n", "'epochz'"),
        ("epochs: three\n", "config.yaml.epochs"),
        ("inner: {gate: -1}\n", "gate must be > 0, got -1.0"),
        ("inner: {sizes: 5}\n", "config.yaml.inner.sizes"),
        ("- 1\n- 2\n", "mapping at the top level"),
        ("a: [1, 2\n", "not valid YAML"),
    ],
)
def test_errors_name_file_and_key(tmp_path, text, needle):
    path = tmp_path / "config.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_config(path, Outer)
    assert needle in str(info.value)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_fixed_length_tuple_types_apply_per_position():
    cfg = from_dict(Outer, {"inner": {"span": [3, 4]}})
    assert cfg.inner.span == (3.0, 4) and isinstance(cfg.inner.span[0], float)
    with pytest.raises(ValueError, match=r"inner.span\[1\]"):
        from_dict(Outer, {"inner": {"span": [3, 4.5]}})
    with pytest.raises(ValueError, match="expected 2 values"):
        from_dict(Outer, {"inner": {"span": [3]}})


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match="config file not found"):
        load_config(tmp_path / "nope.yaml", Outer)
