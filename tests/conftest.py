import os
import tempfile

# offscreen rendering without a display: must be chosen before mujoco is imported
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("CROWDSKILL_PROGRESS", "0")
# a test that evaluates on a test seed must not count in the committed test ledger
os.environ.setdefault("CROWDSKILL_LEDGER",
                      os.path.join(tempfile.mkdtemp(prefix="crowdskill-"), "test-ledger.jsonl"))
