"""A model that runs in a worker process: ``load_fmu_model(..., isolate=True)``.

:class:`IsolatedModel` keeps the model contract (names, nominals, bounds,
batched ``propagate`` / ``output``, ``propagate_jacobian`` / ``output_jacobian``
with the backend's own method) while the FMU lives in a ``spawn`` worker. One
call is one round trip: the batch, ``u`` and the times go through shared memory
(buffers sized for :data:`MIN_ROWS` or ``4 (2 nx + 1)`` rows, whichever is more;
a larger batch travels pickled instead), and one byte each way through a pipe
says "go" and "done" (errors and the Jacobians' small results travel pickled). The worker computes with the same code as the
in-process model, so the numbers are the same bit for bit.

If the FMU's code crashes the worker, the call raises
:class:`~fmukf.errors.FMUCrashError` naming the FMU, the FMI function, the
signal and the simulation time; if one FMI call does not return within
``call_timeout`` seconds (:mod:`fmukf.isolation.watchdog`; waiting for an answer
then polls the pipe, one ``poll`` per round trip), the worker is killed and the
call raises :class:`~fmukf.errors.FMUTimeoutError` naming the FMU, the function,
the time and the limit. Either way the worker's extracted files are removed and
every later call raises the same error. Other errors of the worker are raised
in the caller with their own type and message. The worker ends with the caller's
process, however that dies (:mod:`fmukf.isolation.lifeline`; the kernel's
parent-death signal where the model is loaded in the main thread, else a watch of
the pipe from the caller).
"""

from __future__ import annotations

import atexit
import importlib
import os
import select
import signal
import tempfile
import threading
import traceback
import weakref
from pathlib import Path
from typing import Callable

import numpy as np

from fmukf.errors import FMUError, FmukfError
from fmukf.isolation import breadcrumb, process
from fmukf.isolation.watchdog import Watchdog
from fmukf.models.base import Model

#: smallest batch (rows) the shared buffers hold
MIN_ROWS = 64
#: how the call limit of an isolated model is changed, for the message of a stopped worker
TIMEOUT_HINT = ("allow longer calls with load_fmu_model(..., call_timeout=S) or [fmu] "
                "call_timeout = S (0: no limit)")

_live: "weakref.WeakSet[IsolatedModel]" = weakref.WeakSet()


@atexit.register
def _close_live_models() -> None:
    """At exit, stop the workers still open, so that they remove their extracted files
    (registered after multiprocessing's own exit handler, so it runs before that one
    terminates daemonic workers by a signal)."""
    for model in list(_live):
        try:
            model.close()
        except Exception:  # noqa: BLE001 - exiting anyway
            pass


# ---- the worker -----------------------------------------------------------------------


def _describe_error(exc: BaseException) -> tuple:
    """An exception as plain data: it is rebuilt with its type and message in the caller."""
    attrs = {}
    for k, v in vars(exc).items():
        if isinstance(v, (int, float, str, bool, type(None), np.ndarray)):
            attrs[k] = v
    return (type(exc).__module__, type(exc).__qualname__, str(exc), attrs,
            "".join(traceback.format_exception(exc)))


def _serve(conn, crumb_buffer, temp_root: str, pdeathsig: bool, p_buffer, x_buffer, y_buffer,
           load, path: str, options: dict) -> None:
    """The worker's loop: load the model, then answer requests until told to stop (or until
    the caller's process is gone: :func:`~fmukf.isolation.process.start_worker`).

    Protocol (one byte each way through the pipe's socket, then maybe a pickled
    message): ``p`` / ``o`` = propagate / output of the batch in shared memory with
    ``n, t0, t1, u`` in the parameter buffer, answered ``k`` (result in shared
    memory); ``m`` = a pickled request follows, answered ``m`` + a pickled
    ``(status, value)``. Errors are always answered ``m`` + ``("error", ...)``.
    """
    process.start_worker(crumb_buffer, temp_root, pdeathsig=pdeathsig)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the caller handles Ctrl-C and stops us
    fd = conn.fileno()
    crumb = breadcrumb.current()

    def reply(status, value) -> None:
        crumb.leave()  # waiting for the next request is not an FMI call
        os.write(fd, b"m")
        conn.send((status, value))

    try:
        model = load(path, **options)
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the caller
        reply("error", _describe_error(exc))
        return
    nx, nu = model.nx, model.nu
    P = np.frombuffer(p_buffer, dtype=np.float64)
    X = np.frombuffer(x_buffer, dtype=np.float64)
    Y = np.frombuffer(y_buffer, dtype=np.float64)
    reply("ok", dict(state_names=model.state_names, input_names=model.input_names,
                     output_names=model.output_names,
                     state_nominals=np.asarray(model.state_nominals, dtype=float),
                     state_bounds=tuple(np.asarray(b, dtype=float) for b in model.state_bounds)))
    while True:
        try:
            op = os.read(fd, 1)
        except OSError:
            op = b""
        if not op:  # the caller is gone
            break
        try:
            if op in (b"p", b"o"):
                n = int(P[0])
                Xb = X[:n * nx].reshape(n, nx)
                u = P[3:3 + nu].copy()
                out = model.propagate(Xb, u, P[1], P[2]) if op == b"p" else \
                    model.output(Xb, u, P[1])
                Y[:out.size] = out.reshape(-1)
                crumb.leave()
                os.write(fd, b"k")
                continue
            request = conn.recv()
            name, args = request[0], request[1:]
            if name == "close":
                break
            if name == "propagate":
                reply("ok", model.propagate(*args))
            elif name == "output":
                reply("ok", model.output(*args))
            elif name == "propagate_jacobian":
                reply("ok", model.propagate_jacobian(*args))
            elif name == "output_jacobian":
                reply("ok", model.output_jacobian(*args))
            elif name == "call":
                function, args = args[0], args[1:]
                reply("ok", function(model, *args))
            else:
                raise ValueError(f"unknown request {name!r}")
        except BaseException as exc:  # noqa: BLE001
            reply("error", _describe_error(exc))
    close = getattr(model, "close", None)
    if close is not None:
        close()


def _rebuild_error(module: str, qualname: str, message: str, attrs: dict, text: str):
    try:
        cls = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
        if not (isinstance(cls, type) and issubclass(cls, BaseException)):
            raise TypeError
        exc = cls.__new__(cls)
        exc.args = (message,)
        exc.__dict__.update(attrs)
    except Exception:  # noqa: BLE001 - a type the caller cannot import
        exc = FmukfError(f"{qualname}: {message}")
    exc.worker_traceback = text
    return exc


def _estimate_parameters(model, names):
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        route = model.estimate_parameters(names)
    return route, [(str(w.message), w.category) for w in caught], \
        bool(getattr(model, "route_warned", False))


def _set_parameters(model, values) -> None:
    model.set_parameters(values)


def _restart_reference(model) -> None:
    model.restart_reference()


def _propagate_with(model, X, theta, u, t0, t1):
    return model.propagate_with(X, theta, u, t0, t1)


def _output_with(model, X, theta, u, t):
    return model.output_with(X, theta, u, t)


# ---- the caller's side ----------------------------------------------------------------


class IsolatedModel(Model):
    """The model ``load(path, **options)`` makes, run in a worker process; see the module
    docstring. ``load`` is a module-level function (the worker imports it by name), in
    practice the in-process loader of :func:`~fmukf.models.fmu_factory.load_fmu_model`.
    ``call_timeout``: seconds one FMI call may run before the worker is stopped (0: no
    limit)."""

    def compiled_refusal(self) -> str | None:
        return ("the model runs in an isolated worker process (isolate=True), where the "
                "compiled core is not bound")

    def __init__(self, load: Callable[..., Model], path: str | Path,
                 call_timeout: float = breadcrumb.DEFAULT_CALL_TIMEOUT, **options):
        self.path = Path(path)
        ctx = process.context()
        self.call_timeout = process.check_call_timeout(call_timeout)
        self._crumb_buffer, self._crumb = process.new_breadcrumb(self.call_timeout)
        self._watchdog = Watchdog(self._crumb)
        self._conn, child = ctx.Pipe()
        self._fd = self._conn.fileno()
        self._poll = None
        if self.call_timeout > 0:
            self._poll = select.poll()
            self._poll.register(self._fd, select.POLLIN)
        self._crashed: FmukfError | None = None
        self._closed = False
        # the shared buffers are sized before the worker tells the sizes: from the FMU's
        # description (read here, cheap)
        from fmukf.fmu.description import read_description

        d = read_description(self.path)
        nx = len(d.states)
        ny = max(len(d.outputs), len(options.get("outputs") or ()), nx, 1)
        self._rows = max(MIN_ROWS, 4 * (2 * nx + 1))
        self._p_buffer = ctx.RawArray("d", 3 + max(len(d.inputs), len(options.get("inputs") or ())))
        self._x_buffer = ctx.RawArray("d", self._rows * max(nx, 1))
        self._y_buffer = ctx.RawArray("d", self._rows * ny)
        self._capacity_y = self._rows * ny
        self._P = np.frombuffer(self._p_buffer, dtype=np.float64)
        self._X = np.frombuffer(self._x_buffer, dtype=np.float64)
        self._Y = np.frombuffer(self._y_buffer, dtype=np.float64)
        # the kernel's parent-death signal follows the thread that starts the worker: only
        # the main thread is sure to outlive the model (others: the worker watches a pipe)
        pdeathsig = threading.current_thread() is threading.main_thread()
        self._worker = ctx.Process(
            target=_serve, name=f"fmukf-worker {self.path.name}", daemon=True,
            args=(child, self._crumb_buffer, tempfile.gettempdir(), pdeathsig,
                  self._p_buffer, self._x_buffer, self._y_buffer, load, str(self.path),
                  options))
        self._worker.start()
        child.close()
        _live.add(self)
        try:
            meta = self._answer()
        except BaseException:
            self.close()
            raise
        self.state_names = tuple(meta["state_names"])
        self.input_names = tuple(meta["input_names"])
        self.output_names = tuple(meta["output_names"])
        self._nominals = meta["state_nominals"]
        self._bounds = meta["state_bounds"]

    # ---- metadata ---------------------------------------------------------------------
    @property
    def state_nominals(self) -> np.ndarray:
        return self._nominals.copy()

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._bounds[0].copy(), self._bounds[1].copy()

    @property
    def worker_pid(self) -> int | None:
        """Process id of the worker (None once it has ended)."""
        return self._worker.pid if self._worker.exitcode is None else None

    # ---- the round trip ---------------------------------------------------------------
    def _wait(self) -> None:
        """Until the worker's answer can be read; kill the worker and raise
        :class:`~fmukf.errors.FMUTimeoutError` when one of its FMI calls hangs."""
        ms = 1000 * self._watchdog.interval()
        while not self._poll.poll(ms):
            hung = self._watchdog.check()
            if hung is not None and self._worker.exitcode is None:
                self._worker.kill()
                self._worker.join()
                process.reap(self._worker, self._crumb)
                self._crashed = process.timeout_error(hung, self.call_timeout, TIMEOUT_HINT)
                raise self._crashed

    def _answer(self):
        """Wait for the worker's answer: None (result in shared memory) or its value."""
        try:
            if self._poll is not None:
                self._wait()
            token = os.read(self._fd, 1)
            if token == b"k":
                return None
            if token == b"m":
                status, value = self._conn.recv()
                if status == "error":
                    raise _rebuild_error(*value)
                return value
        except (EOFError, OSError):
            pass
        except KeyboardInterrupt:
            # the answer in flight would answer the next request: stop the worker
            self._worker.kill()
            self._worker.join()
            process.reap(self._worker, self._crumb)
            self._crashed = FMUError(f"{self.path.name}: its worker process was stopped by an "
                                     f"interrupt; load the model again")
            raise
        raise self._worker_died()

    def _send(self, token: bytes, message=None):
        if self._crashed is not None:
            raise self._crashed
        try:
            os.write(self._fd, token)
            if message is not None:
                self._conn.send(message)
        except OSError:
            raise self._worker_died() from None
        return self._answer()

    def _request(self, *message):
        return self._send(b"m", message)

    def _worker_died(self) -> FmukfError:
        self._worker.join(5.0)
        code = self._worker.exitcode
        process.reap(self._worker, self._crumb)
        if code is not None and code < 0:
            self._crashed = process.crash_error(code, self._crumb, self.path.name)
            return self._crashed
        self._crashed = FMUError(
            f"the worker process of {self.path.name} ended with exit status {code} before it "
            f"answered (see its messages above; a script that loads an FMU with isolate=True "
            f"must do its work under 'if __name__ == \"__main__\":', as multiprocessing's "
            f"spawn start method re-imports the main script)")
        return self._crashed

    def _batch(self, token: bytes, X: np.ndarray, width: int, u: np.ndarray, t0: float,
               t1: float) -> np.ndarray:
        n = X.shape[0]
        if n > self._rows or n * width > self._capacity_y:  # too big to share: pickled
            name = "propagate" if token == b"p" else "output"
            args = (u, t0, t1) if token == b"p" else (u, t0)
            return self._request(name, np.ascontiguousarray(X), *args)
        P = self._P
        P[0], P[1], P[2] = n, t0, t1
        P[3:3 + u.size] = u
        self._X[:X.size] = X.reshape(-1)
        self._send(token)
        return self._Y[:n * width].reshape(n, width).copy()

    def _propagate_batch(self, X: np.ndarray, u: np.ndarray, t0: float, t1: float) -> np.ndarray:
        return self._batch(b"p", X, self.nx, u, t0, t1)

    def _output_batch(self, X: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        return self._batch(b"o", X, self.ny, u, t, t)

    def propagate_jacobian(self, x, u, t0, t1, method=None):
        """``(x1, F)`` computed by the worker's model (its own method, e.g. sensitivities)."""
        return self._request("propagate_jacobian", np.asarray(x, dtype=float),
                             None if u is None else np.asarray(u, dtype=float),
                             float(t0), float(t1), method)

    def output_jacobian(self, x, u, t, method="central"):
        """``(y, H)`` computed by the worker's model."""
        return self._request("output_jacobian", np.asarray(x, dtype=float),
                             None if u is None else np.asarray(u, dtype=float), float(t),
                             method)

    def call(self, function, *args):
        """``function(model, *args)`` in the worker, on the worker's model; one round trip.

        ``function`` must be importable (a module-level function); arguments and
        result travel pickled. Whole loops over the model (``Estimator.run``) go
        this way, so that they cost one round trip instead of several per sample.
        """
        return self._request("call", function, *args)

    # ---- estimated parameters (fmukf.models.parameters), one round trip each ---------------
    def estimate_parameters(self, names):
        """The worker model's ``estimate_parameters``; its route line (and a warning
        it gave) come back here."""
        route, caught, self.route_warned = self.call(_estimate_parameters, list(names))
        for message, category in caught:
            import warnings
            warnings.warn(message, category, stacklevel=2)
        return route

    route_warned = False
    """Whether the worker model's :meth:`estimate_parameters` said its route as a warning
    (:attr:`fmukf.models.fmu_plant.FmuPlant.route_warned`)."""

    def restart_reference(self) -> None:
        self.call(_restart_reference)

    def set_parameters(self, values) -> None:
        self.call(_set_parameters, np.asarray(values, dtype=float))

    def propagate_with(self, X, theta, u, t0, t1):
        return self.call(_propagate_with, np.asarray(X, dtype=float),
                         np.asarray(theta, dtype=float), u, float(t0), float(t1))

    def output_with(self, X, theta, u, t):
        return self.call(_output_with, np.asarray(X, dtype=float),
                         np.asarray(theta, dtype=float), u, float(t))

    # ---- lifecycle --------------------------------------------------------------------
    def close(self) -> None:
        """Stop the worker (it frees the FMU and removes its extracted files). Every later
        call raises :class:`~fmukf.errors.FMUError` ("... is closed"), as for an
        in-process model, and never writes to the closed pipe's descriptor number (which
        the next file this process opens may hold)."""
        if self._closed:
            return
        if self._worker.exitcode is None and self._crashed is None:
            try:
                os.write(self._fd, b"m")
                self._conn.send(("close",))
            except OSError:
                pass
            self._worker.join(10.0)
            if self._worker.exitcode is None:
                self._worker.kill()
                self._worker.join()
        process.reap(self._worker, self._crumb)
        self._conn.close()
        self._closed = True
        self._crashed = FMUError(f"{self.path.name} is closed (its worker process was "
                                 f"stopped); load the model again to use it")

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            if self._worker.exitcode is None:
                self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
