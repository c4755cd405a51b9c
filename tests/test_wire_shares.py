"""A law's shares on the wire (wire/fast.py): the shares record and the estimate layout read
flat, each check a receiver makes on them."""

from __future__ import annotations

import math

import pytest

from rallypoint.wire.codec import decode, decode_any, encode
from rallypoint.wire.fast import (
    estimate_shares,
    pack_estimate,
    pack_shares,
    share_fields,
)
from rallypoint.wire.messages import DecodeError, EstimateMsg


def test_a_shares_record_round_trips_exactly() -> None:
    share = (1.5, -2.25, 1e-300, 3.0e12)
    k, got = share_fields(pack_shares(7, 42, 0.42, share), 7, 4)
    assert (k, got) == (42, share)


def test_an_estimate_record_reads_as_the_flat_share_x_v_u_z() -> None:
    payload = pack_estimate(3, 10, 0.1, 1.0, 2.0, (0.5, -0.5), 0.3)
    assert share_fields(payload, 3, 5) == (10, (1.0, 2.0, 0.3, 0.5, -0.5))
    # the general codec's estimate says the same
    general = encode(EstimateMsg(vehicle=3, k=10, t=0.1, x=1.0, v=2.0, z=(0.5, -0.5), u=0.3))
    assert share_fields(general, 3, 5) == (10, (1.0, 2.0, 0.3, 0.5, -0.5))
    assert estimate_shares(2) == ("x", "v", "u", "z1", "z2")


@pytest.mark.parametrize(
    ("payload", "vehicle", "width", "reason"),
    [
        (pack_shares(7, 1, 0.0, (1.0, 2.0)), 8, 2, "key"),  # another vehicle's record
        (pack_shares(7, 1, 0.0, (1.0, 2.0)), 7, 3, "size"),  # not the law's width
        (pack_shares(7, 1, 0.0, (1.0, 2.0))[:-1], 7, 2, "size"),  # truncated
        (pack_estimate(7, 1, 0.0, 1.0, 2.0, (0.5,), 0.0), 6, 4, "key"),
        (pack_estimate(7, 1, 0.0, 1.0, 2.0, (0.5,), 0.0), 7, 3, "size"),
    ],
)
def test_a_receiver_rejects_what_does_not_fit(
    payload: bytes, vehicle: int, width: int, reason: str
) -> None:
    with pytest.raises(DecodeError) as err:
        share_fields(payload, vehicle, width)
    assert err.value.reason == reason


def test_nothing_non_finite_is_sent_or_taken() -> None:
    with pytest.raises(DecodeError):
        pack_shares(1, 0, 0.0, (math.nan,))
    with pytest.raises(DecodeError):
        pack_shares(1, 0, 0.0, ())  # at least one float
    good = bytearray(pack_shares(1, 0, 0.0, (1.0,)))
    good[-8:] = bytes.fromhex("000000000000f07f")  # +inf, little-endian
    with pytest.raises(DecodeError):
        share_fields(bytes(good), 1, 1)


def test_the_general_decoder_names_a_shares_record_rather_than_misreading_it() -> None:
    with pytest.raises(DecodeError, match="shares record"):
        decode_any(pack_shares(1, 0, 0.0, (1.0,)))
    with pytest.raises(DecodeError, match="shares record"):
        decode(pack_shares(1, 0, 0.0, (1.0,)), EstimateMsg)
