"""The formats splatpress is compared with, through PlayCanvas splat-transform (npm ``@playcanvas/splat-transform``).

- Niantic SPZ (``.spz``), PlayCanvas SOG (``.sog``, WebP textures in a zip) and PlayCanvas ``.compressed.ply``;
  each is encoded from an INRIA ``point_cloud.ply`` and decoded back to a plain ``.ply`` by the same CLI.
- The CLI is installed locally from ``benchmarks/node/package.json`` and its lock file (``npm ci``), pinned to
  :data:`SPLAT_TRANSFORM_VERSION`; ``node_modules`` is not committed. splat-transform 3.x declares Node >= 22 but
  runs on Node 20 (npm prints an ``EBADENGINE`` warning; an unpinned install on Node 20 would pick 2.7.1).
- SOG compresses the SH bands with a k-means over 45-dimensional points (a palette of up to 64K entries) on a
  WebGPU device (Dawn, npm ``webgpu``). Without a GPU, Dawn can use Mesa's CPU Vulkan driver lavapipe; the
  lavapipe of Debian 12 (Mesa 22.3) lacks features Dawn requires ("Vulkan shaderUniform*ArrayDynamicIndexing
  required"), Mesa 25 from ``bookworm-backports`` works. :func:`webgpu_setup` looks for an adapter as the system
  is; failing that it fetches that Mesa (and the Vulkan loader when missing) with ``apt-get download`` into a
  cache folder and points the Vulkan loader at it (``VK_DRIVER_FILES``/``VK_ICD_FILENAMES``, ``LD_LIBRARY_PATH``):
  nothing is installed into the system. Without any adapter SOG falls back to ``-g cpu`` (a single-threaded
  kd-tree assignment, hours for 200K splats) with fewer k-means iterations. Every setting that ran is recorded.

Decoded files: splat-transform writes the INRIA property names in another order and no normals, which
``splatpress.scene.read_ply`` accepts as they are. ``.compressed.ply`` stores opacity as 8 bits of sigmoid(o),
so fully opaque splats decode to o = +inf; :func:`to_inria_ply` replaces non-finite opacity logits by
±:data:`OPACITY_LOGIT_LIMIT` (sigmoid of it is 1 or 0 in float32) and reports how many it changed.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

SPLAT_TRANSFORM_PACKAGE = "@playcanvas/splat-transform"
SPLAT_TRANSFORM_VERSION = "3.10.2"
NODE_DIR = Path(__file__).resolve().parent / "node"
CACHE = Path(os.environ.get("SPLATPRESS_CACHE", Path.home() / ".cache" / "splatpress")).expanduser()
#: |logit| standing in for a decoded opacity of exactly 1 (or 0): float32 sigmoid(±16.7) is 1 (or 1e-7).
OPACITY_LOGIT_LIMIT = 16.7
#: where a Mesa with a lavapipe Dawn accepts comes from, on Debian 12.
MESA_SUITE = "bookworm-backports"
DEBIAN_MIRROR = "http://deb.debian.org/debian"

FORMATS = {"spz": ".spz", "sog": ".sog", "compressed.ply": ".compressed.ply"}


class PeerError(RuntimeError):
    """A peer tool failed; the message carries the command's last output lines."""


@dataclass
class GpuSetup:
    """How splat-transform's WebGPU finds a device: ``adapter`` None means none was found (SOG then runs ``-g cpu``)."""

    env: dict[str, str]
    adapter: str | None
    driver: str
    log: list[str] = field(default_factory=list)

    def describe(self) -> str:
        return f"{self.adapter} via {self.driver}" if self.adapter else f"no WebGPU adapter ({self.driver})"


@dataclass
class PeerRun:
    """One peer format on one input: the encoded file, its plain-``.ply`` decode and how both ran."""

    format: str
    input: str
    file: str
    decoded_ply: str
    bytes: int
    encode_s: float
    decode_s: float
    settings: dict
    encode_cmd: list[str]
    decode_cmd: list[str]
    notes: list[str] = field(default_factory=list)
    reused: bool = False


def _tail(text: str, lines: int = 8) -> str:
    kept = [line for line in text.strip().splitlines() if "artificially reduced" not in line]
    return "\n".join(kept[-lines:])


# ---------------------------------------------------------------------------------------------- installation


def splat_transform_bin(node_dir: Path = NODE_DIR) -> Path:
    return node_dir / "node_modules" / ".bin" / "splat-transform"


def installed_version(node_dir: Path = NODE_DIR) -> str | None:
    meta = node_dir / "node_modules" / "@playcanvas" / "splat-transform" / "package.json"
    try:
        return json.loads(meta.read_text())["version"]
    except (OSError, ValueError, KeyError):
        return None


def ensure_splat_transform(node_dir: Path = NODE_DIR, quiet: bool = False) -> Path:
    """Install the pinned splat-transform into ``node_dir/node_modules`` unless it is there; returns the CLI path.

    Uses ``npm ci`` against the committed lock file (exact versions of the whole tree); without a lock file,
    ``npm install --save-exact`` of :data:`SPLAT_TRANSFORM_VERSION`. Idempotent.
    """
    exe = splat_transform_bin(node_dir)
    if exe.exists() and installed_version(node_dir) == SPLAT_TRANSFORM_VERSION:
        return exe
    for tool in ("node", "npm"):
        if shutil.which(tool) is None:
            raise PeerError(f"{tool} not found: splat-transform needs Node.js (>= 20) and npm")
    node_dir.mkdir(parents=True, exist_ok=True)
    if (node_dir / "package-lock.json").is_file():
        cmd = ["npm", "ci", "--no-audit", "--no-fund"]
    else:
        cmd = ["npm", "install", "--save-exact", "--no-audit", "--no-fund",
               f"{SPLAT_TRANSFORM_PACKAGE}@{SPLAT_TRANSFORM_VERSION}"]
    if not quiet:
        print(f"installing {SPLAT_TRANSFORM_PACKAGE}@{SPLAT_TRANSFORM_VERSION} into {node_dir} ({' '.join(cmd)})",
              flush=True)
    proc = subprocess.run(cmd, cwd=node_dir, capture_output=True, text=True)
    if proc.returncode != 0:
        raise PeerError(f"{' '.join(cmd)} failed in {node_dir}:\n{_tail(proc.stdout + proc.stderr)}")
    got = installed_version(node_dir)
    if got != SPLAT_TRANSFORM_VERSION or not exe.exists():
        raise PeerError(f"{node_dir}: installed splat-transform {got}, expected {SPLAT_TRANSFORM_VERSION}")
    return exe


# ---------------------------------------------------------------------------------------------- WebGPU adapter


def list_gpus(exe: Path, env: dict[str, str]) -> tuple[list[str], str]:
    """Adapters splat-transform's WebGPU sees with ``env`` (``--list-gpus``), and its output."""
    proc = subprocess.run([str(exe), "--list-gpus"], capture_output=True, text=True, env=env, timeout=300)
    out = proc.stdout + proc.stderr
    return re.findall(r"^\s*\[\d+\]\s+(.+?)\s*$", out, flags=re.MULTILINE), out


def _base_env() -> dict[str, str]:
    env = dict(os.environ)
    if not env.get("XDG_RUNTIME_DIR"):  # Mesa's window-system code complains on every start without one
        run_dir = CACHE / "xdg-runtime"
        run_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        env["XDG_RUNTIME_DIR"] = str(run_dir)
    return env


def _has_vulkan_loader() -> bool:
    try:
        ctypes.CDLL("libvulkan.so.1")
        return True
    except OSError:
        return False


def _debian_codename() -> str | None:
    try:
        text = Path("/etc/os-release").read_text()
    except OSError:
        return None
    if not re.search(r"^ID=\"?debian\"?$", text, flags=re.MULTILINE):
        return None
    match = re.search(r"^VERSION_CODENAME=\"?(\w+)\"?$", text, flags=re.MULTILINE)
    return match.group(1) if match else None


def fetch_lavapipe(root: Path | None = None, log: list[str] | None = None) -> tuple[Path, Path | None, str] | None:
    """Mesa's ``mesa-vulkan-drivers`` from :data:`MESA_SUITE` (and ``libvulkan1`` if the system has no Vulkan
    loader), downloaded with ``apt-get download`` through a private apt state and unpacked into ``root``.

    Returns (lavapipe ICD json, folder to put on ``LD_LIBRARY_PATH`` or None, Mesa version), or None where that is
    not possible (no apt, not Debian 12, download failed; reasons appended to ``log``). Reuses an earlier unpack.
    """
    log = log if log is not None else []
    root = root or CACHE / "lavapipe"
    done = root / "fetched.json"
    if done.is_file():
        meta = json.loads(done.read_text())
        if Path(meta["icd"]).is_file():
            return Path(meta["icd"]), Path(meta["lib_dir"]) if meta.get("lib_dir") else None, meta["mesa"]
    codename = _debian_codename()
    if codename != "bookworm" or shutil.which("apt-get") is None or shutil.which("dpkg-deb") is None:
        log.append(f"cannot fetch Mesa from {MESA_SUITE}: needs Debian 12 with apt-get and dpkg-deb "
                   f"(found {codename or 'another system'})")
        return None
    apt = root / "apt"
    for sub in ("lists/partial", "cache/archives/partial"):
        (apt / sub).mkdir(parents=True, exist_ok=True)
    sources = apt / "sources.list"
    sources.write_text(f"deb {DEBIAN_MIRROR} {codename} main\ndeb {DEBIAN_MIRROR} {MESA_SUITE} main\n")
    opts = ["-o", f"Dir::Etc::sourcelist={sources}", "-o", "Dir::Etc::sourceparts=-",
            "-o", f"Dir::State::Lists={apt / 'lists'}", "-o", f"Dir::Cache={apt / 'cache'}",
            "-o", "APT::Sandbox::User=root" if os.geteuid() == 0 else "APT::Sandbox::User=",
            "-q"]
    proc = subprocess.run(["apt-get", *opts, "update"], capture_output=True, text=True)
    if proc.returncode != 0:
        log.append(f"apt-get update ({MESA_SUITE}) failed: {_tail(proc.stdout + proc.stderr, 3)}")
        return None
    debs = apt / "debs"
    debs.mkdir(exist_ok=True)
    wanted = [f"mesa-vulkan-drivers/{MESA_SUITE}"] + ([] if _has_vulkan_loader() else ["libvulkan1"])
    proc = subprocess.run(["apt-get", *opts, "download", *wanted], cwd=debs, capture_output=True, text=True)
    if proc.returncode != 0:
        log.append(f"apt-get download {' '.join(wanted)} failed: {_tail(proc.stdout + proc.stderr, 3)}")
        return None
    unpacked = root / "root"
    mesa = "?"
    for deb in sorted(debs.glob("*.deb")):
        subprocess.run(["dpkg-deb", "-x", str(deb), str(unpacked)], check=True)
        if deb.name.startswith("mesa-vulkan-drivers_"):
            mesa = deb.name.split("_")[1]
    libs = sorted(unpacked.glob("usr/lib/*/libvulkan_lvp.so"))
    if not libs:
        log.append(f"no libvulkan_lvp.so in {unpacked}")
        return None
    icd = root / "lvp_icd.json"
    icd.write_text(json.dumps({"file_format_version": "1.0.0",
                               "ICD": {"library_path": str(libs[0]), "api_version": "1.3.0"}}, indent=1) + "\n")
    lib_dir = libs[0].parent if not _has_vulkan_loader() else None
    missing = subprocess.run(["ldd", str(libs[0])], capture_output=True, text=True).stdout
    if "not found" in missing:
        log.append("lavapipe has unresolved libraries: "
                   + ", ".join(line.split()[0] for line in missing.splitlines() if "not found" in line))
    done.write_text(json.dumps({"icd": str(icd), "lib_dir": str(lib_dir) if lib_dir else None, "mesa": mesa}) + "\n")
    return icd, lib_dir, mesa


def webgpu_setup(exe: Path, fetch: bool = True) -> GpuSetup:
    """Find a WebGPU adapter for splat-transform: as the system is, then through a fetched lavapipe."""
    env = _base_env()
    log: list[str] = []
    found, out = list_gpus(exe, env)
    if found:
        return GpuSetup(env, found[0], "the system's Vulkan drivers", log)
    reason = next((line.strip() for line in out.splitlines()
                   if "Warning:" in line and "artificially" not in line), "no adapter listed")
    log.append(f"system Vulkan: {reason}")
    if not fetch:
        return GpuSetup(env, None, "system Vulkan only; fetching Mesa disabled", log)
    got = fetch_lavapipe(log=log)
    if got is None:
        return GpuSetup(env, None, "; ".join(log), log)
    icd, lib_dir, mesa = got
    env = dict(env, VK_DRIVER_FILES=str(icd), VK_ICD_FILENAMES=str(icd))
    if lib_dir is not None:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(p for p in (str(lib_dir), env.get("LD_LIBRARY_PATH")) if p)
    found, out = list_gpus(exe, env)
    driver = f"Mesa {mesa} lavapipe from {MESA_SUITE} (Vulkan on the CPU, unpacked in {icd.parent})"
    if found:
        return GpuSetup(env, found[0], driver, log)
    log.append(f"{driver}: {_tail(out, 3)}")
    return GpuSetup(_base_env(), None, "; ".join(log), log)


# ---------------------------------------------------------------------------------------------- encode / decode


def sog_settings(gpu: GpuSetup, iterations: int, cpu_iterations: int) -> dict:
    """SOG options: adapter 0 and ``iterations`` with a hardware adapter, ``cpu_iterations`` on a CPU one (Mesa's
    llvmpipe: 15–18 min per k-means iteration for these scenes), else ``-g cpu`` and ``cpu_iterations``."""
    if gpu.adapter:
        on_cpu = "llvmpipe" in gpu.adapter.lower()
        return {"gpu": "0", "adapter": gpu.adapter, "driver": gpu.driver,
                "sh_iterations": cpu_iterations if on_cpu else iterations}
    return {"gpu": "cpu", "adapter": None, "driver": gpu.driver, "sh_iterations": cpu_iterations}


def format_settings(fmt: str, sog: dict | None = None) -> dict:
    """Every setting of ``fmt`` as splat-transform runs it (its defaults spelled out)."""
    base = {"tool": f"splat-transform {SPLAT_TRANSFORM_VERSION}", "sh_bands": 3}
    if fmt == "spz":
        return base | {"spz_version": 4}
    if fmt == "compressed.ply":
        return base | {"layout": "256-splat chunks, min/max per chunk; 11/10/11-bit position and scale, "
                                  "2+10+10+10-bit rotation, 8-bit RGBA colour, 8-bit SH"}
    if fmt == "sog":
        assert sog is not None
        return base | {"max_workers": 4} | sog
    raise ValueError(f"unknown format {fmt!r}")


def _options(fmt: str, settings: dict) -> list[str]:
    if fmt == "spz":
        return ["--spz-version", str(settings["spz_version"])]
    if fmt == "sog":
        return ["-g", str(settings["gpu"]), "-i", str(settings["sh_iterations"]),
                "--max-workers", str(settings["max_workers"])]
    return []


def _run_timed(cmd: list[str], env: dict[str, str], timeout: float | None) -> float:
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise PeerError(f"timed out after {timeout:.0f} s: {' '.join(cmd)}") from None
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise PeerError(f"exit {proc.returncode}: {' '.join(cmd)}\n{_tail(proc.stdout + proc.stderr)}")
    return seconds


def to_inria_ply(path: Path) -> list[str]:
    """Make a splat-transform ``.ply`` decode readable by ``splatpress.scene.read_ply``, in place; returns notes.

    Non-finite opacity logits (an 8-bit opacity of 255 or 0 decodes to ±inf) become ±OPACITY_LOGIT_LIMIT. Other
    properties are left as written (read_ply matches them by name; the order and the missing normals are fine).
    """
    from plyfile import PlyData, PlyElement

    ply = PlyData.read(str(path))
    data = ply["vertex"].data
    notes = []
    if "opacity" in (data.dtype.names or ()):
        opacity = data["opacity"]
        bad = ~np.isfinite(opacity)
        if bad.any():
            fixed = data.copy()
            pos = np.isposinf(opacity).sum()
            fixed["opacity"] = np.where(np.isnan(opacity), opacity,
                                        np.clip(opacity, -OPACITY_LOGIT_LIMIT, OPACITY_LOGIT_LIMIT))
            PlyData([PlyElement.describe(fixed, "vertex")], text=False, byte_order="<").write(str(path))
            notes.append(f"{int(bad.sum()):,} non-finite opacity logits ({int(pos):,} +inf, i.e. opacity 1) "
                         f"set to ±{OPACITY_LOGIT_LIMIT}")
    return notes


def _sidecar(file: Path) -> Path:
    return file.with_name(file.name + ".run.json")


def _input_key(ply: Path) -> dict:
    st = ply.stat()
    return {"input": str(ply.resolve()), "input_bytes": st.st_size, "input_mtime_ns": st.st_mtime_ns}


def run_peer(exe: Path, fmt: str, ply: Path, work: Path, settings: dict, env: dict[str, str],
             timeout: float | None = None, reuse: bool = False, stem: str | None = None) -> PeerRun:
    """Encode ``ply`` to ``fmt`` in ``work`` and decode it back to a plain ``.ply``, timing both (wall seconds).

    With ``reuse``, an earlier run with the same input file and settings (its ``<file>.run.json``) is taken as is,
    timings included.
    """
    work.mkdir(parents=True, exist_ok=True)
    stem = stem or fmt.replace(".", "_")
    file = work / f"{stem}{FORMATS[fmt]}"
    decoded = work / f"{stem}.decoded.ply"
    key = _input_key(ply) | {"format": fmt, "settings": settings}
    side = _sidecar(file)
    if reuse and side.is_file() and file.is_file() and decoded.is_file():
        rec = json.loads(side.read_text())
        if rec.get("key") == key:
            run = PeerRun(**rec["run"])
            run.reused = True
            return run
    enc_cmd = [str(exe), "-w", "-q", "--no-tty", str(ply), *_options(fmt, settings), str(file)]
    dec_cmd = [str(exe), "-w", "-q", "--no-tty", str(file), str(decoded)]
    encode_s = _run_timed(enc_cmd, env, timeout)
    decode_s = _run_timed(dec_cmd, env, timeout)
    notes = to_inria_ply(decoded)
    run = PeerRun(fmt, str(ply), str(file), str(decoded), file.stat().st_size, encode_s, decode_s, settings,
                  enc_cmd, dec_cmd, notes)
    side.write_text(json.dumps({"key": key, "run": asdict(run)}, indent=1) + "\n")
    return run
