"""scripts/gpu_shader_asm.py: reads each compute shader's program binary back from the driver, counts the
assembly it carries by instruction kind, and refuses bad input in one line."""
from __future__ import annotations

import runpy
from pathlib import Path

import pandas as pd
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "gpu_shader_asm.py"
ASM = runpy.run_path(str(SCRIPT))

# NV_compute_program5 as NVIDIA's binaries carry it (declarations, a label, a loop, typed instructions).
PROGRAM = """!!NVcp5.0
OPTION NV_shader_atomic_float;
GROUP_SIZE 32 32;
SHARED_MEMORY 16640;
SHARED shared_mem[] = { program.sharedmem };
TEMP R0, R1;
PARAM c[2] = { program.local[0..1] };
main:
MOV.S R0.x, {0, 0, 0, 0};
REP.S ;
SGE.S.CC HC.x, R0.x, c[0].x;   # loop exit
BRK (NE.x);
TXF.F R1.x, R0, handle(D0.x), 2D;
TXGO.F R1, R0, handle(D0.x), 2D;
I2F.S R1.y, R0.x;
MAD.F R1.z, R1.y, c[1].x, R1.x;
FLR.F R1.w, R1.z;
ADD.S R0.x, R0.x, {1, 0, 0, 0};
ATOMS.ADD.F32 R1.x, R1.z, shared_mem[R0.x];
STS.F32 R1.x, shared_mem[R0.y];
RCP R1.x, R1.x;
ENDREP ;
BAR ;
END
"""


def test_the_assembly_is_counted_by_kind():
    kinds = ASM["count"](PROGRAM)
    assert {k: kinds[k] for k in ASM["KINDS"]} == {"fp32": 3, "int": 2, "convert": 1, "texture": 2, "atomic": 1,
                                                   "memory": 1, "control": 4, "other": 1}
    assert kinds["instructions"] == 15                       # declarations, labels and markers are not counted


def test_the_assembly_is_found_inside_a_binary():
    blob = b"\x00\x17\xff header" + PROGRAM.encode() + b"\x00\x01 machine code"
    assert ASM["assembly_text"](blob) == PROGRAM.rstrip("\n")
    assert ASM["assembly_text"](b"\x00NIR\x01" * 40) is None


@pytest.mark.gl43
def test_every_variant_is_read_back_from_the_driver(gl, tmp_path):
    """Each variant's compute shaders, their binaries from this driver: the ablated shader compiled differently
    from the method's (its defines reach the program), the gathered form too."""
    out = tmp_path / "asm.csv"
    assert ASM["main"]([str(out), "--resolution", "32", "--radii", "2"]) == 0
    rows = pd.read_csv(out)
    assert set(rows["variant"]) == {v[0] for v in ASM["VARIANTS"]} and (rows["binary_bytes"] > 0).all()
    fused = rows[rows["shader"] == "fused_cs"].set_index("variant")["binary_bytes"]
    assert fused["scatter fetch"] != fused["scatter fetch -optics"] and fused["scatter fetch"] != fused["scatter gather"]
    assert set(rows[rows["variant"] == "scatter culled"]["shader"]) >= {"fused_cs", "bounds_cs"}
    if not rows["assembly"].any():                          # Mesa: serialised NIR, nothing to count
        assert (rows["instructions"] == 0).all() and not (tmp_path / "asm-asm.tgz").exists()


def test_bad_input_is_one_line(tmp_path, capsys):
    for args in (["--radii", "3,x"], ["--radii", "-1"], ["--resolution", "0"]):
        assert ASM["main"]([str(tmp_path / "x.csv"), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err
    assert not (tmp_path / "x.csv").exists()
