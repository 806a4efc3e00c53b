"""The emulators stop on SIGINT even when started with SIGINT ignored, as every background job of a
non-interactive shell is (`cmd &` in a script): Python keeps an inherited SIG_IGN. Two fresh-clone
test runs started that way had both emulators ignore the tests' SIGINT until killed."""
import signal
import subprocess
import sys
import time


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # what the shell does for a background job


def test_reskin_emulator_stops_on_sigint_when_started_with_it_ignored(tmp_path):
    link = tmp_path / "reskin0"
    p = subprocess.Popen([sys.executable, "-m", "tactile_iht.hw.reskin_emulator", "--link", str(link)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=_ignore_sigint)
    try:
        t_end = time.monotonic() + 20
        while not link.exists():
            assert time.monotonic() < t_end and p.poll() is None, p.stdout.read() if p.poll() is not None else "no link"
            time.sleep(0.05)
        with open(f"/proc/{p.pid}/status") as f:
            ign = int(next(ln for ln in f if ln.startswith("SigIgn")).split()[1], 16)
        assert not ign & (1 << (signal.SIGINT - 1))     # the emulator took SIGINT back
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=10) == 0
        assert not link.exists()                        # and cleaned up its link on the way out
    finally:
        if p.poll() is None:
            p.kill()
