"""Runs ``flexarm`` command lines, each in a child process forked from this one.

``python cli_fork_server.py [ARGV...]`` runs ``main(ARGV)`` once (when given), so that
the children start with what a first run loads, then forks a child per request line on
stdin, {"argv": [...], "env": {...}, "stderr": path}: the child sets the environment,
sends stdout to /dev/null and stderr to the file, and exits as ``python -m
flexarm_drake.study.cli ARGV`` does. The server answers {"returncode": ...} (negative
for a signal, as subprocess has it).
"""

import contextlib
import gc
import io
import json
import os
import sys

from flexarm_drake.study.cli import main


def warm_up(argv) -> None:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        main(argv)


def serve() -> None:
    # What the server holds stays out of the children's garbage collections (the
    # standard library's advice for a process that forks without exec): their runs and
    # exits do not traverse it.
    gc.freeze()
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        pid = os.fork()
        if pid == 0:
            os.environ.update(request["env"])
            os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
            os.dup2(os.open(request["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2)
            sys.exit(main(request["argv"]))
        _, status = os.waitpid(pid, 0)
        print(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}), flush=True)


if __name__ == "__main__":
    if sys.argv[1:]:
        warm_up(sys.argv[1:])
    serve()
