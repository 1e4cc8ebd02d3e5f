"""The firmware app's C code: its core compiled with gcc and fed packets encoded by the Python
codec, the same core built for the host (:mod:`sim.fw_core`) as the simulated Crazyflie runs it,
the app compiled for the Cortex-M4 against our declarations of the firmware API
(``firmware/ci/compile.sh``), its log/param tables against the host's expectations, and a flight
against a core whose watchdog was removed (the link-drop test must catch it)."""

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from sim import fw_core, packets
from sim.udp_firmware import APP_LOG_TOC, APP_PARAM_TOC, PARAM_RO, PyCore

FW = os.path.normpath(os.path.join(os.path.dirname(packets.HEADER_PATH), ".."))
FIRMWARE = os.path.dirname(FW)
APP_C = os.path.join(FW, "src", "mbrl_app.c")


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def _need(tool: str) -> None:
    """Fail in CI, skip (with the reason) elsewhere, when ``tool`` is not installed."""
    if shutil.which(tool) is None:
        msg = f"{tool} not installed (apt-get install gcc-arm-none-eabi / gcc)"
        if _in_ci():
            pytest.fail(msg)
        pytest.skip(msg)


@pytest.fixture(scope="module")
def core_bin(tmp_path_factory):
    _need("gcc")
    out = str(tmp_path_factory.mktemp("fw") / "test_core")
    src = [os.path.join(FW, "src", "mbrl_core.c"), os.path.join(FW, "test", "test_core.c")]
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-I" + os.path.join(FW, "src")]
    subprocess.run(["gcc", *flags, *src, "-o", out], check=True, capture_output=True, text=True)
    return out


def _run(binary, lines):
    r = subprocess.run(
        [binary],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        check=True,
        timeout=10,
    )
    return [line.split() for line in r.stdout.splitlines()]


def test_c_decoder_agrees_with_python(core_bin):
    rng = np.random.default_rng(1)
    cases = []
    for _ in range(100):
        pwm = rng.integers(0, 65536, 4)
        seq = int(rng.integers(0, 65536))
        flags = int(rng.choice([0, packets.FLAG_STOP, packets.FLAG_START]))
        cases.append(packets.encode_command(pwm, seq, flags))
    out = _run(core_bin, ["D " + c.hex() for c in cases])
    for c, row in zip(cases, out, strict=True):
        ref = packets.decode_command(c)
        assert row[0] == "D" and int(row[1]) == 0
        assert tuple(int(x) for x in row[2:6]) == ref.pwm
        assert int(row[6]) == ref.seq and int(row[7]) == ref.flags
    bad = _run(core_bin, ["D 000000000000"])  # 6 bytes
    assert int(bad[0][1]) == -1


def test_latch_and_watchdog(core_bin):
    wd = packets.APP_WATCHDOG_MS
    pkt = packets.encode_command([36000, 36000, 40000, 33000], 9).hex()
    out = _run(
        core_bin,
        [
            "O 0",  # nothing received: zero
            f"P 1000 {pkt}",
            "O 1050",
            f"O {1000 + wd}",
            f"O {1001 + wd}",  # fresh, edge, stale
            f"P 2000 {packets.encode_stop(10).hex()}",
            f"P 2010 {pkt}",
            "O 2020",  # latched
            f"P 3000 {packets.encode_command([36000] * 4, 11, packets.FLAG_START).hex()}",
            "O 3001",
            f"P 4294967290 {pkt}",
            "O 5",  # 32-bit tick wrap: 11 ms later is fresh
        ],
    )
    outs = [r[1:] for r in out if r[0] == "O"]
    assert outs[0] == ["0"] * 4
    assert outs[1] == ["35840", "35840", "39936", "32768"] and outs[2] == outs[1]
    assert outs[3] == ["0"] * 4
    assert outs[4] == ["0"] * 4  # the STOP latch holds against later commands
    assert outs[5] == ["35840"] * 4
    assert outs[6] == ["35840", "35840", "39936", "32768"]


def test_c_log_packing_agrees_with_python(core_bin):
    # the app packs what its core outputs: decoded PWMs, multiples of 256
    rng = np.random.default_rng(2)
    cases = [rng.integers(0, 256, 4) * 256 for _ in range(100)] + [np.array([65280, 256, 0, 0])]
    out = _run(core_bin, ["K " + " ".join(str(int(x)) for x in c) for c in cases])
    for c, row in zip(cases, out, strict=True):
        assert row[0] == "K" and int(row[1]) == packets.pack_pwm_hi(c), (c, row)
        assert packets.unpack_pwm_hi(int(row[1])) == tuple(int(x) for x in c)
    # other values: C keeps the high byte (the host's encoder floors the same way before sending)
    (row,) = _run(core_bin, ["K 511 65535 255 1"])
    assert int(row[1]) == 0x0000FF01


def _events(rng, n):
    """A random sequence of packets (valid, STOP, START, wrong length) and output queries."""
    t, ev = 1000.0, []
    for _ in range(n):
        t += float(rng.choice([0.001, 0.01, 0.05, 0.099, 0.1, 0.101, 0.2]))
        r = rng.random()
        if r < 0.5:
            flags = int(rng.choice([0, 0, 0, packets.FLAG_STOP, packets.FLAG_START]))
            pkt = packets.encode_command(
                rng.integers(0, 65536, 4), int(rng.integers(1, 65536)), flags
            )
            ev.append(("P", t, pkt))
        elif r < 0.55:
            ev.append(
                ("P", t, bytes(rng.integers(0, 256, int(rng.integers(0, 12)), dtype=np.uint8)))
            )
        else:
            ev.append(("O", t, b""))
    return ev


def test_host_built_core_is_the_firmware_core():
    _need("gcc")
    core = fw_core.HostCore(packets.APP_WATCHDOG_MS)
    assert core.path.startswith(fw_core.BUILD_DIR) or os.environ.get(fw_core.ENV_LIB)
    # the latch/watchdog cases of test_latch_and_watchdog, through ctypes
    pkt = packets.encode_command([36000, 36000, 40000, 33000], 9)
    assert core.output(0.0) == (0, 0, 0, 0)
    assert core.on_packet(pkt, 1.0) == 0 and core.seq == 9
    assert core.output(1.1) == (35840, 35840, 39936, 32768)
    assert core.output(1.1011) == (0, 0, 0, 0)  # 101 ms: the watchdog
    assert core.on_packet(pkt[:6], 1.2) == -1 and core.n_rejected == 1
    core.on_packet(packets.encode_stop(10), 1.3)
    core.on_packet(pkt, 1.31)
    assert core.latched and core.output(1.32) == (0, 0, 0, 0)
    core.wd_ms = 5  # the param mbrl.wdMs writes the core's field
    core.on_packet(packets.encode_command([36000] * 4, 11, packets.FLAG_START), 2.0)
    assert core.output(2.005) == (35840,) * 4 and core.output(2.0061) == (0,) * 4


def test_ctypes_layout_is_mbrl_core_t(tmp_path):
    _need("gcc")
    fields = [f for f, _ in fw_core.CoreState._fields_]
    prog = tmp_path / "layout.c"
    prog.write_text(
        '#include <stdio.h>\n#include <stddef.h>\n#include "mbrl_core.h"\nint main(void) {\n'
        + "".join(f'  printf("%zu\\n", offsetof(mbrl_core_t, {f}));\n' for f in fields)
        + '  printf("%zu\\n", sizeof(mbrl_core_t));\n  return 0;\n}\n'
    )
    exe = tmp_path / "layout"
    subprocess.run(["gcc", "-I" + os.path.join(FW, "src"), str(prog), "-o", str(exe)], check=True)
    got = [
        int(x) for x in subprocess.run([str(exe)], capture_output=True, text=True).stdout.split()
    ]
    want = [getattr(fw_core.CoreState, f).offset for f in fields]
    assert got == [*want, fw_core.ctypes.sizeof(fw_core.CoreState)]


def test_python_stand_in_agrees_with_the_c_core():
    _need("gcc")
    rng = np.random.default_rng(3)
    c, py = fw_core.HostCore(packets.APP_WATCHDOG_MS), PyCore(packets.APP_WATCHDOG_MS)
    for kind, t, data in _events(rng, 3000):
        if kind == "P":
            assert c.on_packet(data, t) == py.on_packet(data, t)
        assert c.output(t) == py.output(t), (kind, t)
        assert (c.seq, c.latched, c.n_rejected) == (py.seq, py.latched, py.n_rejected)


def test_app_compiles_for_cortex_m4_against_our_firmware_api(tmp_path):
    _need("arm-none-eabi-gcc")
    r = subprocess.run(
        [os.path.join(FIRMWARE, "ci", "compile.sh"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    nm = subprocess.run(
        ["arm-none-eabi-nm", str(tmp_path / "mbrl_app.o")], capture_output=True, text=True
    ).stdout
    defined = {line.split()[-1] for line in nm.splitlines() if " T " in line}
    undefined = {line.split()[-1] for line in nm.splitlines() if line.strip().startswith("U ")}
    # the hooks the firmware calls, and exactly the firmware API declared in firmware/ci/include
    assert {"appMain", "controllerOutOfTree", "controllerOutOfTreeInit"} <= defined
    assert "controllerOutOfTreeTest" in defined
    assert undefined == {
        "appchannelReceivePacket",
        "commanderSetSetpoint",
        "consolePrintf",
        "mbrl_core_init",
        "mbrl_core_on_packet",
        "mbrl_core_output",
        "vPortEnterCritical",
        "vPortExitCritical",
        "xTaskGetTickCount",
    }, undefined


C_TYPES = {"LOG_UINT8": "uint8_t", "LOG_UINT16": "uint16_t", "LOG_UINT32": "uint32_t"}
C_TYPES |= {"PARAM_UINT8": "uint8_t", "PARAM_UINT16": "uint16_t", "PARAM_UINT32": "uint32_t"}


def _tables(src: str, kind: str) -> dict[str, tuple[str, str, bool]]:
    """``{group.name: (type, address expression, read-only)}`` of the app's LOG/PARAM tables."""
    out = {}
    for group, body in re.findall(rf"{kind}_GROUP_START\((\w+)\)(.*?){kind}_GROUP_STOP", src, re.S):
        for ctype, name, addr in re.findall(rf"{kind}_ADD\(([^,]+),\s*(\w+),\s*([^)]+)\)", body):
            flags = [f.strip() for f in ctype.split("|")]
            out[f"{group}.{name}"] = (C_TYPES[flags[0]], addr.strip(), "PARAM_RONLY" in flags)
    return out


def _declared_type(src: str, addr: str) -> str:
    """The C type of a log/param address: ``&var`` (a static) or ``&core.field`` (mbrl_core.h)."""
    var = addr.lstrip("&")
    if var.startswith("core."):
        with open(os.path.join(FW, "src", "mbrl_core.h")) as f:
            hdr = f.read()
        m = re.search(rf"(\w+)\s+{var.split('.')[1]}\s*;", hdr)
    else:
        m = re.search(rf"static\s+(\w+)\s+{var}\s*;", src)
    assert m, f"no declaration of {addr}"
    return m.group(1)


def test_app_log_and_param_tables_match_the_host():
    with open(APP_C) as f:
        src = f.read()
    logs, params = _tables(src, "LOG"), _tables(src, "PARAM")
    assert {k: v[0] for k, v in logs.items()} == packets.APP_LOG_VARS
    assert {k: v[0] for k, v in params.items()} == packets.APP_PARAMS
    assert params["mbrl.stopped"][2] and not params["mbrl.wdMs"][2]
    # each variable is declared with the type its table entry announces
    for name, (ctype, addr, _) in {**logs, **params}.items():
        declared = _declared_type(src, addr)
        assert declared == ctype, (name, declared, ctype)
    # what the host requests in app mode, by name and fetch type
    block = {v.name: v.fetch for v in packets.APP_BLOCK}
    for name, ctype in packets.APP_LOG_VARS.items():
        assert block[name] == ctype, (name, block[name], ctype)
    # and what the simulated Crazyflie announces
    assert dict(APP_LOG_TOC) == packets.APP_LOG_VARS
    assert {n: t for n, t, _ in APP_PARAM_TOC} == packets.APP_PARAMS
    assert {n for n, _, f in APP_PARAM_TOC if f & PARAM_RO} == {"mbrl.stopped"}


def test_normalized_force_round_trips_every_app_pwm():
    # mbrl_app.c sends pwm / 65535.0f; 2026.08's powerDistributionForce stores f * UINT16_MAX in
    # an int32 (truncating): in single precision that is pwm again for every multiple of 256
    pwm = np.arange(256, dtype=np.float32) * np.float32(256)
    f = pwm / np.float32(65535.0)
    back = np.trunc(f * np.float32(65535)).astype(np.int64)
    np.testing.assert_array_equal(back, pwm.astype(np.int64))


def test_first_use_build_is_safe_across_processes(tmp_path):
    # test processes that start together build the library once and all load the same file
    _need("gcc")
    code = (
        "import sys; from sim import fw_core; "
        "print(fw_core.HostCore(100, fw_core.build(out_dir=sys.argv[1])).path)"
    )
    env = {**os.environ, "PYTHONPATH": os.path.dirname(FIRMWARE)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=env
        )
        for _ in range(4)
    ]
    paths = {p.communicate(timeout=60)[0].strip() for p in procs}
    assert all(p.returncode == 0 for p in procs)
    assert len(paths) == 1 and os.path.exists(paths.pop())
    assert [f for f in os.listdir(tmp_path) if f.endswith(".so")] == [
        os.path.basename(fw_core.build(out_dir=str(tmp_path)))
    ]


def test_without_a_c_compiler_the_sim_says_it_runs_the_python_stand_in(monkeypatch):
    from sim import udp_firmware

    monkeypatch.delenv(fw_core.ENV_LIB, raising=False)
    monkeypatch.setattr(fw_core, "compiler", lambda: None)
    core, note = udp_firmware.make_core(packets.APP_WATCHDOG_MS)
    assert isinstance(core, PyCore)
    assert note.startswith("firmware core: PYTHON FALLBACK") and "no C compiler" in note
