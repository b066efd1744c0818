"""sma.dbc against test-vectors.json: cantools must load the DBC and decode (and encode) every
valid vector of a listed node to the meaning the vectors give, and flag every invalid one of a
listed identifier by the DBC alone: its length (no excess bytes), a signal outside its range
(channel 9, duty 101, a reserved bit), or a value no value description names (an unknown NMT
command, state or EMCY code). Run: python dbc_vectors.py"""

import json
import pathlib
import sys
from typing import Any

import cantools
from cantools.database.can import Database as CanDatabase

HERE = pathlib.Path(__file__).resolve().parent.parent
FAULTS = ["open_circuit", "overcurrent", "overtemperature", "on_time_limit", "command_timeout"]
FAULT_SIGNALS = ["OpenCircuit", "Overcurrent", "Overtemperature", "OnTimeLimit", "CommandTimeout"]


def expected_signals(d: dict[str, Any]) -> dict[str, Any]:
    k = d["kind"]
    if k == "nmt":
        return {"Command": d["command"], "Node": d["node"]}
    if k == "heartbeat":
        return {"State": d["state"]}
    if k == "command":
        return {"Seq": d["seq"], **{f"Duty{i}": v for i, v in enumerate(d["duty_pct"])}}
    if k == "status":
        s: dict[str, Any] = {
            "Channel": d["channel"],
            "SeqSeen": d["seq_seen"],
            "Duty": d["duty_pct"],
            "Current": d["current_ma"],
            "Temperature": d["temperature_c"],
            "Activated": int(d["activated"]),
        }
        for f, sig in zip(FAULTS, FAULT_SIGNALS, strict=True):
            s[sig] = int(f in d["faults"])
        return s
    if k == "emcy":
        ch = "board_wide" if d["channel"] is None else f"channel_{d['channel']}"
        return {"ErrorCode": d["code"], "ErrorRegister": d["error_register"], "Channel": ch}
    raise ValueError(f"unknown kind {k}")


# What a DBC cannot express: a reserved bit inside the EMCY error-register byte (a range on the
# byte cannot tell bit 2 from the defined bits around it).
NOT_SEEN_BY_A_DBC = {"emcy error register voltage bit (never set by our boards)"}


def flagged(db: CanDatabase, fid: int, data: bytes) -> str | None:
    """Why cantools' reading of the DBC calls this frame invalid, or None."""
    msg = db.get_message_by_frame_id(fid)
    try:
        values = msg.decode(data, decode_choices=False, allow_excess=False)
    except cantools.database.DecodeError as e:
        return f"does not decode: {e}"
    assert isinstance(values, dict), values
    for sig in msg.signals:
        v = values[sig.name]
        # decode_choices=False: every value is a number.
        assert isinstance(v, int | float), (sig.name, v)
        if sig.minimum is not None and v < sig.minimum:
            return f"{sig.name} = {v} below {sig.minimum}"
        if sig.maximum is not None and v > sig.maximum:
            return f"{sig.name} = {v} above {sig.maximum}"
        if sig.choices and v not in sig.choices:
            return f"{sig.name} = {v} has no value description"
    return None


def main() -> int:
    db = cantools.database.load_file(str(HERE / "sma.dbc"), strict=True)
    assert isinstance(db, CanDatabase), f"sma.dbc is not a CAN database: {type(db)}"
    vectors = json.loads((HERE / "test-vectors.json").read_text())["vectors"]
    ids = {m.frame_id for m in db.messages}
    checked, failures = 0, []
    flagged_n = 0
    for v in vectors:
        fid, data = int(v["id"], 16), bytes.fromhex(v["data"])
        if fid not in ids:
            continue
        why = flagged(db, fid, data)
        if "decoded" not in v:
            if why is None and v["name"] not in NOT_SEEN_BY_A_DBC:
                failures.append(f"{v['name']}: invalid ({v['error']}) but the DBC takes it")
            elif why is not None and v["name"] in NOT_SEEN_BY_A_DBC:
                failures.append(f"{v['name']}: flagged ({why}); drop it from NOT_SEEN_BY_A_DBC")
            flagged_n += 1
            continue
        if why is not None:
            failures.append(f"{v['name']}: valid but flagged: {why}")
        decoded = db.decode_message(fid, data)
        assert isinstance(decoded, dict), decoded
        got = {k: (str(x) if hasattr(x, "name") else x) for k, x in decoded.items()}
        want = expected_signals(v["decoded"])
        for key, val in want.items():
            g = got.get(key)
            if isinstance(val, float):
                same = isinstance(g, int | float) and abs(g - val) < 1e-6
            else:
                same = g == val
            if not same:
                failures.append(f"{v['name']}: {key} decodes to {g!r}, vectors say {val!r}")
        raw = db.decode_message(fid, data, decode_choices=False)
        assert isinstance(raw, dict), raw
        enc = db.encode_message(fid, raw)
        if enc != data:
            failures.append(f"{v['name']}: re-encodes to {enc.hex()}, vectors say {data.hex()}")
        checked += 1
    for f in failures:
        print("FAIL", f)
    print(
        f"sma.dbc: {len(db.messages)} messages, {checked} valid and {flagged_n} invalid vectors "
        f"checked, {len(failures)} failures"
    )
    return 1 if failures or checked < 20 or flagged_n < 20 else 0


if __name__ == "__main__":
    sys.exit(main())
