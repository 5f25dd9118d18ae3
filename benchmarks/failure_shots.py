"""Screenshots of a run's failures in the workbench, as a user would look at them: the
workbench served on a checkpoint and a ``maple eval`` folder, headless Chromium on its
Failures tab; for each chosen route its first infraction is opened (the scene as the closed
loop drove it, the window at the policy's last replan before it: the rollout shown is the
model's imagination there) and then played in the Closed loop tab (the simulated drive with
the latest replan's imagined paths beside the simulated ones), one PNG each.

    .venv/bin/python benchmarks/failure_shots.py --checkpoint runs/s0/cpu/rl \\
        --eval runs/s0/eval-rl --routes ConstructionObstacleTwoWays:7000000 --out shots/

Prints what the Failures and Closed loop tabs said for each route (their notes and tables).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-quic"]


def _wait(cond, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.1)
    raise SystemExit(f"error: timed out waiting for {what}")


def _pick(page, label: str, option: str) -> None:
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def _close_notices(page) -> None:
    close = page.locator(".mantine-Notification-closeButton")
    for _ in range(min(close.count(), 4)):
        try:
            close.first.click(timeout=2_000)
        except Exception:  # noqa: BLE001 - a notice that closed by itself meanwhile
            break


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--eval", required=True, help="a maple eval output folder")
    ap.add_argument("--routes", required=True, help="comma-separated route ids")
    ap.add_argument("--out", default="shots")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    from workbench.app.server import WorkbenchApp
    from workbench.session import load_checkpoint

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise SystemExit("error: Debian's chromium is not installed (scripts/setup-browser.sh)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="failure-shots-"))
    lm = load_checkpoint(args.checkpoint, name="model", trust_config=True)
    app = WorkbenchApp({"model": lm}, scenes_dir=tmp / "scenes", recordings_dir=tmp / "recs",
                       port=0, eval_dir=args.eval)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, args=ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.set_default_timeout(120_000)
            page.goto(app.url)
            view = app.wait_for_clients(1, timeout=120)[0]
            page.get_by_text("Ready:").wait_for()
            page.get_by_role("tab", name="Failures").click()
            page.get_by_role("button", name="Load eval").click()
            page.get_by_text("worst first").first.wait_for()
            fp = view.failures
            for rid in args.routes.split(","):
                label = next((o for o in fp.pick.options if o.startswith(rid)), None)
                if label is None:
                    print(f"{rid}: no infraction in this run")
                    continue
                _pick(page, "Infraction", label)
                _wait(lambda label=label: fp.pick.value == label, 30, "the infraction")
                page.get_by_role("button", name="Open infraction").click()
                page.get_by_text("Opened").first.wait_for()
                _wait(view.idle, 180, "the rerun")
                _close_notices(page)
                page.wait_for_timeout(1500)
                stem = rid.replace(":", "-")
                page.screenshot(path=str(out / f"{stem}-opened.png"))
                print(f"== {rid}: {label}\n{fp.note.content}")
                page.get_by_role("button", name="Play closed loop").click()
                _wait(lambda: (view.replay is not None and view.replay.file == "closed loop"
                               and view.idle()), 600, "the closed loop")
                page.get_by_role("tab", name="Closed loop").click()
                page.wait_for_timeout(2000)
                _close_notices(page)
                page.screenshot(path=str(out / f"{stem}-closed-loop.png"))
                cl = getattr(view, "closed_loop", None)
                if cl is not None and getattr(cl, "table", None) is not None:
                    print(cl.table.content)
                page.get_by_role("button", name="Back to live scene").first.click()
                _wait(lambda: view.replay is None, 60, "back to live")
                page.get_by_role("tab", name="Failures").click()
            browser.close()
    finally:
        app.stop()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
