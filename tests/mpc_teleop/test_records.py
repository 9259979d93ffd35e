"""The step's records: a constructor that fills the instance at once, the same frozen dataclass."""

import dataclasses
import pickle

import numpy as np
import pytest

from mpc_teleop.controller import ControlOutput, Diagnostics
from mpc_teleop.laws.base import LawInput, SpeedDecision
from mpc_teleop.laws.mpc import MpcStep
from mpc_teleop.laws.solvers import QpResult
from mpc_teleop.obstacles import PathScan
from mpc_teleop.operator import OperatorInput, SanitizedInput
from mpc_teleop.progress import Reference
from mpc_teleop.records import fast_frozen
from mpc_teleop.state import AttitudeCommand, VehicleState
from mpc_teleop.step_inputs import ScreenedInputs
from mpc_teleop.supervisor import Event, Observation, Verdict

RECORDS = [
    Diagnostics,
    ControlOutput,
    AttitudeCommand,
    VehicleState,
    LawInput,
    SpeedDecision,
    MpcStep,
    QpResult,
    PathScan,
    OperatorInput,
    SanitizedInput,
    Reference,
    ScreenedInputs,
    Event,
    Observation,
    Verdict,
]


def _reference_init(cls):
    """The __init__ that dataclasses writes for ``cls`` (a fresh frozen dataclass of its fields)."""
    spec = [(f.name, f.type, f) for f in dataclasses.fields(cls)]
    fields = [
        (n, t, dataclasses.field(default=f.default))
        if f.default is not dataclasses.MISSING
        else (n, t, dataclasses.field(default_factory=f.default_factory))
        if f.default_factory is not dataclasses.MISSING
        else (n, t)
        for n, t, f in spec
    ]
    return dataclasses.make_dataclass(cls.__name__, fields, frozen=True)


@pytest.mark.parametrize("cls", RECORDS, ids=lambda c: c.__name__)
def test_same_instances_as_the_dataclass_constructor(cls):
    ref = _reference_init(cls)
    fields = dataclasses.fields(cls)
    values = {f.name: object() for f in fields}
    a, b = cls(**values), ref(**values)
    assert vars(a) == vars(b) and list(vars(a)) == [f.name for f in fields]
    # positionally, and with every default left out
    assert vars(cls(*values.values())) == vars(a)
    required = {
        f.name: values[f.name]
        for f in fields
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }
    x, y = cls(**required), ref(**required)
    for f in fields:
        vx, vy = getattr(x, f.name), getattr(y, f.name)
        if isinstance(vx, np.ndarray):  # a default factory: a fresh array per instance
            assert np.array_equal(vx, vy) and vx is not getattr(cls(**required), f.name)
        else:
            assert vx is vy or vx == vy
    if required:
        with pytest.raises(TypeError):
            cls()  # the required fields stay required


@pytest.mark.parametrize("cls", RECORDS, ids=lambda c: c.__name__)
def test_still_frozen_and_a_dataclass(cls):
    values = {f.name: 1.0 for f in dataclasses.fields(cls)}
    obj = cls(**values)
    name = dataclasses.fields(cls)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(obj, name, 2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        delattr(obj, name)
    assert obj == cls(**values) and hash(obj) == hash(cls(**values))
    assert getattr(dataclasses.replace(obj, **{name: 3.0}), name) == 3.0
    assert pickle.loads(pickle.dumps(obj)) == obj
    assert repr(obj).startswith(f"{cls.__name__}({name}=1.0")


def test_refuses_classes_it_would_change():
    @dataclasses.dataclass
    class Mutable:
        x: float

    @dataclasses.dataclass(frozen=True)
    class Checked:
        x: float

        def __post_init__(self) -> None:
            if self.x < 0:
                raise ValueError("x < 0")

    @dataclasses.dataclass(frozen=True, slots=True)
    class Slotted:
        x: float

    @dataclasses.dataclass(frozen=True, kw_only=True)
    class KeywordOnly:
        x: float

    for cls in (Mutable, Checked, Slotted, KeywordOnly, int):
        with pytest.raises(TypeError):
            fast_frozen(cls)
