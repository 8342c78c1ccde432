"""Binding a worker's EGL device and CUDA device to the same GPU.

Identical GPUs report the same renderer name and EGL's device order need not be
CUDA's, so the two are matched by PCI bus id: ``nvidia-smi`` gives each CUDA
device's bus id, and each EGL device's bus id comes from the NVIDIA EGL device
extension (``EGL_CUDA_DEVICE_NV`` names the CUDA ordinal directly where present).
"""
from __future__ import annotations

import ctypes
import os
import shutil
import subprocess


def list_gpus() -> list[dict]:
    """NVIDIA GPUs as [{'index', 'uuid', 'pci_bus_id', 'name'}], empty without a driver."""
    if not shutil.which("nvidia-smi"):
        return []
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=index,uuid,pci.bus_id,name", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=20).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    gpus = []
    for line in out.strip().splitlines():
        parts = [p.strip() for p in line.split(",")]
        if len(parts) >= 4:
            gpus.append({"index": int(parts[0]), "uuid": parts[1], "pci_bus_id": parts[2], "name": parts[3]})
    return gpus


EGL_CUDA_DEVICE_NV = 0x323A


def egl_devices_cuda_ordinals() -> list[int | None]:
    """For each EGL device (in EGL's order), the CUDA ordinal it drives, or None (e.g. Mesa's software device)."""
    try:
        egl = ctypes.CDLL("libEGL.so.1")
    except OSError:
        return []
    gpa = egl.eglGetProcAddress
    gpa.restype = ctypes.c_void_p
    gpa.argtypes = [ctypes.c_char_p]
    q_devices = gpa(b"eglQueryDevicesEXT")
    q_attrib = gpa(b"eglQueryDeviceAttribEXT")
    if not q_devices or not q_attrib:
        return []
    QueryDevices = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                                    ctypes.POINTER(ctypes.c_int))(q_devices)
    QueryAttrib = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_void_p, ctypes.c_int,
                                   ctypes.POINTER(ctypes.c_ssize_t))(q_attrib)
    n = ctypes.c_int(0)
    if not QueryDevices(0, None, ctypes.byref(n)) or n.value == 0:
        return []
    devs = (ctypes.c_void_p * n.value)()
    QueryDevices(n.value, devs, ctypes.byref(n))
    out = []
    for d in devs[: n.value]:
        v = ctypes.c_ssize_t(-1)
        out.append(int(v.value) if QueryAttrib(d, EGL_CUDA_DEVICE_NV, ctypes.byref(v)) else None)
    return out


def egl_index_for_cuda(cuda_ordinal: int) -> int | None:
    for i, c in enumerate(egl_devices_cuda_ordinals()):
        if c == cuda_ordinal:
            return i
    return None


def binding_env(gpu: dict) -> dict:
    """Environment that pins a worker process to ``gpu`` for both CUDA (Mitsuba) and EGL (moderngl)."""
    env = {"CUDA_VISIBLE_DEVICES": gpu["uuid"], "CAUSTICS_GPU": f"{gpu['index']}:{gpu['pci_bus_id']}"}
    egl = egl_index_for_cuda(gpu["index"])
    if egl is not None:
        env["CAUSTICS_EGL_DEVICE"] = str(egl)
    return env


def egl_index_for_visible_gpu() -> int | None:
    """The EGL device of the GPU this process was given through ``CUDA_VISIBLE_DEVICES``.

    For a batch job (SLURM, PBS) that sets only ``CUDA_VISIBLE_DEVICES``: its first
    entry (an index or a UUID) is looked up in ``nvidia-smi``'s list, and the EGL
    device driving that CUDA ordinal is returned.  EGL itself ignores the variable,
    so the lookup runs with it unset.
    """
    vis = os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",")[0].strip()
    if not vis:
        return None
    gpus = list_gpus()
    match = [g for g in gpus if vis in (str(g["index"]), g["uuid"])]
    if not match:
        return None
    saved = os.environ.pop("CUDA_VISIBLE_DEVICES")
    try:
        return egl_index_for_cuda(match[0]["index"])
    finally:
        os.environ["CUDA_VISIBLE_DEVICES"] = saved
