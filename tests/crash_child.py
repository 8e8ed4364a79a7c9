"""A child that comes up and crashes at once: exercises the launcher's backoff."""

import sys
import time

print("ready", flush=True)
time.sleep(0.2)
sys.exit(3)
