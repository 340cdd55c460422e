"""The lab: headless push tests and what is built on them (envelopes, sweeps, tuning, benchmarks).

Nothing here imports the server: these run in a script, a CI job or a worker process.
"""

from app.lab.pushtest import TRACE, PushTestResult, PushTestSpec, run_push_test, trace_columns

__all__ = ["TRACE", "PushTestResult", "PushTestSpec", "run_push_test", "trace_columns"]
