"""``python -m cosim.tools.fuzz --worker FMU``: the child process of a fuzz run (internal)."""
import argparse

from cosim.tools.fuzz.executor import worker_main

if __name__ == "__main__":
    _ap = argparse.ArgumentParser(description="cosim.tools.fuzz worker (internal; use rcci-cosim fuzz)")
    _ap.add_argument("--worker", required=True)
    worker_main(_ap.parse_args().worker)
