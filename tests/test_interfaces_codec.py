"""The codec's validation: every non-finite number, over-long list and inconsistent sonar
array is refused wherever it sits, by encode and by decode; everything else passes."""

from __future__ import annotations

import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interfaces.codec import MAX_LIST_LEN, MessageError, decode, encode
from interfaces.messages import (
    Blob,
    BlobList,
    CmdVel,
    ControllerState,
    Message,
    NodeStatus,
    Odometry,
    SimFrame,
    SimTruth,
    SonarGeometry,
    SonarScan,
)

SONAR = SonarScan(ranges=[2.5] * 16, ages=[0.1] * 16, valid=[True] * 16, max_range=5.0, stamp=1.0)
BLOBS = BlobList(
    blobs=[
        Blob(colour="box", bearing=0.1, size=0.2, range=1.0),
        Blob(colour="goal", bearing=-0.3, size=0.1, range=2.5),
    ],
    stamp=1.0,
    tick=3,
)
ODOM = Odometry(x=1.0, y=2.0, theta=0.5, linear=0.1, angular=0.0, stamp=0.4, tick=4)
TRUTH = SimTruth(episode=1, tick=4, box_in_goal=False, robot_x=1.0, robot_y=1.0, robot_theta=0.0,
                 box_x=2.0, box_y=2.0, box_theta=0.0, stamp=0.4)
GEOMETRY = SonarGeometry(angles=[0.0, 0.5], beam_width=0.3, min_range=0.1, max_range=5.0)
FRAME = SimFrame(tick=4, odom=ODOM, sonar=SONAR, blobs=BLOBS, truth=TRUTH)
VALID: list[Message] = [
    SONAR,
    BLOBS,
    CmdVel(linear=0.1, angular=-0.2, tick=4, stamp=0.4),
    ODOM,
    TRUTH,
    ControllerState(subtask="approach", state=17, action=2, episode=1, step=9, paused=False,
                    reason="", stamp=0.4, tick=4),
    NodeStatus(node="sim-base", state="ok", dropped={"k": 2}, stamp=3.0),
    GEOMETRY,
    FRAME,
]


@pytest.mark.parametrize("message", VALID, ids=lambda m: type(m).__name__)
def test_valid_messages_round_trip(message: Message) -> None:
    assert decode(encode(message), type(message)) == message


def test_huge_finite_values_pass_although_their_sum_overflows() -> None:
    scan = msgspec.structs.replace(SONAR, ranges=[1e308] * 16, max_range=1e308, stamp=1e308)
    assert decode(encode(scan), SonarScan) == scan


NON_FINITE = [
    pytest.param(msgspec.structs.replace(VALID[2], linear=math.nan),
                 r"CmdVel\.linear is not finite", id="scalar"),
    pytest.param(msgspec.structs.replace(SONAR, ranges=[2.5] * 3 + [math.inf] + [2.5] * 12),
                 r"SonarScan\.ranges\[3\] is not finite \(inf\)", id="list-item"),
    pytest.param(msgspec.structs.replace(SONAR, ages=[-math.inf] + [0.1] * 15),
                 r"SonarScan\.ages\[0\]", id="negative-infinity"),
    pytest.param(msgspec.structs.replace(SONAR, stamp=math.nan), r"SonarScan\.stamp",
                 id="beside-lists"),
    pytest.param(
        msgspec.structs.replace(BLOBS, blobs=[
            BLOBS.blobs[0], msgspec.structs.replace(BLOBS.blobs[1], bearing=math.nan)]),
        r"BlobList\.blobs\[1\]\.bearing", id="nested-message"),
    pytest.param(msgspec.structs.replace(TRUTH, robot_x=math.inf), r"SimTruth\.robot_x",
                 id="truth"),
    pytest.param(msgspec.structs.replace(FRAME, odom=msgspec.structs.replace(ODOM, x=math.nan)),
                 r"SimFrame\.odom\.x is not finite", id="frame-part"),
]


@pytest.mark.parametrize(("message", "named"), NON_FINITE)
def test_non_finite_numbers_are_refused_by_encode_and_decode_naming_the_value(
    message: Message, named: str
) -> None:
    with pytest.raises(MessageError, match=named):
        encode(message)
    payload = msgspec.msgpack.encode(message)  # what a faulty or hostile peer could send
    with pytest.raises(MessageError, match=named):
        decode(payload, type(message))


def test_a_float_where_the_type_says_int_is_still_checked_on_encode() -> None:
    built = CmdVel(linear=0.0, angular=0.0, tick=math.nan)  # type: ignore[arg-type]
    with pytest.raises(MessageError, match=r"CmdVel\.tick is not finite"):
        encode(built)


class _Future(Message, frozen=True):
    """A message of field types no message has yet: they are checked all the same."""

    maybe: float | None = None
    grid: list[list[float]] = []


def test_fields_of_other_types_are_checked_too() -> None:
    assert decode(encode(_Future(maybe=1.0, grid=[[1.0], [2.0]])), _Future).grid == [[1.0], [2.0]]
    with pytest.raises(MessageError, match=r"_Future\.maybe is not finite"):
        decode(msgspec.msgpack.encode(_Future(maybe=math.nan)), _Future)
    with pytest.raises(MessageError, match=r"_Future\.grid\[1\]\[0\] is not finite"):
        decode(msgspec.msgpack.encode(_Future(grid=[[1.0], [math.inf]])), _Future)


def test_long_lists_inconsistent_sonar_and_bad_geometry_are_refused() -> None:
    many = [2.5] * (MAX_LIST_LEN + 1)
    with pytest.raises(MessageError, match=rf"SonarScan\.ranges has {MAX_LIST_LEN + 1} items"):
        decode(msgspec.msgpack.encode(msgspec.structs.replace(SONAR, ranges=many)), SonarScan)
    blobs = msgspec.structs.replace(BLOBS, blobs=[BLOBS.blobs[0]] * (MAX_LIST_LEN + 1))
    with pytest.raises(MessageError, match=r"BlobList\.blobs has"):
        encode(blobs)
    with pytest.raises(MessageError, match="differ in length"):
        encode(msgspec.structs.replace(SONAR, valid=[True] * 15))
    with pytest.raises(MessageError, match="max_range must exceed"):
        encode(msgspec.structs.replace(GEOMETRY, max_range=0.1))
    torn = msgspec.structs.replace(FRAME, sonar=msgspec.structs.replace(SONAR, ages=[0.1] * 3))
    with pytest.raises(MessageError, match="differ in length"):  # in a frame's scan too
        decode(msgspec.msgpack.encode(torn), SimFrame)


def test_wrong_types_and_garbage_are_refused() -> None:
    with pytest.raises(MessageError, match="not a valid SonarScan"):
        decode(encode(VALID[2]), SonarScan)
    with pytest.raises(MessageError, match="not a valid CmdVel"):
        decode(b"\x00garbage", CmdVel)
    with pytest.raises(MessageError, match="exceeds"):
        decode(b"\x93" * 100_000, CmdVel)


ANY_FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0]),
)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    ranges=st.lists(ANY_FLOAT, min_size=16, max_size=16),
    stamp=ANY_FLOAT,
    bearings=st.lists(ANY_FLOAT, max_size=4),
)
def test_refused_exactly_when_some_value_is_not_finite(
    ranges: list[float], stamp: float, bearings: list[float]
) -> None:
    scan = msgspec.structs.replace(SONAR, ranges=ranges, stamp=stamp)
    blobs = BlobList(
        blobs=[Blob(colour="box", bearing=b, size=0.1, range=1.0) for b in bearings], stamp=1.0
    )
    for message, values in ((scan, [*ranges, stamp]), (blobs, bearings)):
        payload = msgspec.msgpack.encode(message)
        if all(math.isfinite(v) for v in values):
            assert decode(payload, type(message)) == message
        else:
            with pytest.raises(MessageError, match="is not finite"):
                decode(payload, type(message))


def test_a_frame_without_a_scan_and_commands_that_skip_one_round_trip() -> None:
    unscanned = msgspec.structs.replace(FRAME, sonar=None)
    assert decode(encode(unscanned), SimFrame) == unscanned
    skip = CmdVel(linear=0.1, angular=0.0, tick=4, stamp=0.4, scan_next=False)
    assert decode(encode(skip), CmdVel) == skip


def test_a_command_that_asks_for_every_scan_encodes_as_before_the_field_existed() -> None:
    class OldCmdVel(Message, frozen=True, tag="CmdVel"):
        linear: float
        angular: float
        tick: int = 0
        stamp: float = 0.0

    command = CmdVel(linear=0.1, angular=-0.2, tick=4, stamp=0.4)
    assert msgspec.msgpack.decode(encode(command), type=OldCmdVel) == OldCmdVel(0.1, -0.2, 4, 0.4)
    assert decode(msgspec.msgpack.encode(OldCmdVel(0.1, -0.2, 4, 0.4)), CmdVel) == command
    assert command.scan_next
