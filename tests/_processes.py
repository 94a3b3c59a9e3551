"""Test helper: a command SIGKILLed mid-run, once its output folder holds some chunks."""

import os
import signal
import subprocess
import time
from pathlib import Path

from boundjax.store import results

ROOT = Path(__file__).resolve().parents[1]


def kill_after_chunks(cmd: list, out: Path, n: int = 3, children: bool = False) -> list:
    """Start ``cmd`` (this checkout on its PYTHONPATH), SIGKILL it once ``n`` chunks are in
    ``out``'s manifest (or after 120 s); returns the processes it had started when
    ``children`` (psutil), else []."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    started = []
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if children and not started:
                import psutil

                started = psutil.Process(proc.pid).children(recursive=True)
            if (out / "manifest.json").exists() and len(results.read_manifest(out).chunks) >= n:
                break
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    return started
