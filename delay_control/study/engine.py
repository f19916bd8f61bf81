"""The engine: a plan's chunks as dask.distributed tasks, embedded in this process or on a cluster.

Embedded (the default) is a scheduler and one worker in this process (``inproc://``, no port), one
thread per core: the C kernels drop the GIL, so threads use every core without pickling anything.
With ``--scheduler tcp://HOST:8786`` (or ``DASK_SCHEDULER_ADDRESS``) the same tasks go to an existing
cluster; its workers must see the results directory (each writes its own chunk files there).  A task
whose worker dies runs again elsewhere (dask's ``allowed-failures``); its file is the same either way.
A plan of one chunk with no cluster asked for runs inline, without dask (``sweep``: 28 runs).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from delay_control.core.errors import ConfigError
from delay_control.study.chunks import run_chunk, simulate_chunk
from delay_control.study.plan import ListPlan

ENV = 'DASK_SCHEDULER_ADDRESS'
#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT = 10.0


class Engine:
    """Where tasks run; a context manager that starts (embedded) or joins (cluster) dask when first needed.

    Args:
        scheduler: A scheduler's address (``tcp://HOST:8786``); ``None``: ``$DASK_SCHEDULER_ADDRESS``, else embedded.
        client: A ``distributed.Client`` to use as it is (tests: a ``LocalCluster``'s).
        threads: Embedded: worker threads (default: the cores).

    """

    def __init__(self, scheduler: str | None = None, *, client: Any = None, threads: int | None = None) -> None:
        self.address = scheduler or os.environ.get(ENV) or None
        self.threads = threads or os.cpu_count() or 1
        self._client = client
        self._own: list[Any] = []

    @property
    def where(self) -> str:
        """The engine, for a progress line."""
        if self._client is not None and not self._own:
            return f'cluster {self._client.scheduler.address}'
        return f'cluster {self.address}' if self.address else f'embedded, {self.threads} threads'

    def client(self) -> Any:
        """The dask client (started or connected on first use)."""
        if self._client is None:
            from distributed import Client, LocalCluster  # noqa: PLC0415 -- the 'study' extra

            if self.address:
                try:
                    self._client = Client(self.address, timeout=CONNECT_TIMEOUT)
                except (OSError, TimeoutError) as err:
                    raise ConfigError(f'cannot reach the Dask scheduler at {self.address}: {err}') from None
                self._own.append(self._client)
            else:
                cluster = LocalCluster(processes=False, n_workers=1, threads_per_worker=self.threads,
                                       dashboard_address='127.0.0.1:0')
                self._client = Client(cluster)
                self._own += [self._client, cluster]
        return self._client

    def close(self) -> None:
        """Stop what this engine started (a cluster it joined keeps running)."""
        for thing in self._own:
            thing.close()
        self._own.clear()
        self._client = None

    def __enter__(self) -> Engine:
        """Return self."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close."""
        self.close()

    def run(self, plan: Any, chunks: Iterable[int], out_dir: str | None,
            done: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
        """Run ``chunks`` of ``plan`` as tasks; call ``done(summary)`` as each ends; return the summaries.

        On an exception (Ctrl-C) the tasks not yet finished are cancelled; finished chunks stay written.
        """
        chunks = list(chunks)
        if not chunks:
            return []
        if len(chunks) == 1 and self._client is None and not self.address:
            summary = run_chunk(plan, chunks[0], out_dir, serial=False)
            if done:
                done(summary)
            return [summary]
        from distributed import as_completed  # noqa: PLC0415 -- the study extra, as above

        client = self.client()
        where = self.address or 'the embedded scheduler'
        try:
            [shared] = client.scatter([plan], broadcast=True, hash=False, timeout=CONNECT_TIMEOUT)
        except TimeoutError:
            raise ConfigError(f'the Dask scheduler at {where} has no workers (start some: dask worker {where})'
                              ) from None
        futures = [client.submit(run_chunk, shared, c, out_dir, pure=False, key=f'chunk-{c}-{os.urandom(4).hex()}')
                   for c in chunks]
        out = []
        try:
            for fut in as_completed(futures):
                summary = fut.result()
                out.append(summary)
                if done:
                    done(summary)
        except (ModuleNotFoundError, RuntimeError) as err:
            client.cancel(futures, force=True)
            if isinstance(err, ModuleNotFoundError) or 'deserializ' in str(err):
                first = (str(err).strip().splitlines() or [type(err).__name__])[0]
                raise ConfigError(f'the scheduler or a worker at {where} cannot load delay_control\'s tasks ({first}); '
                                  'install this package, the same version, on the scheduler and every worker') from None
            raise
        except BaseException:
            client.cancel(futures, force=True)
            raise
        return sorted(out, key=lambda s: s['chunk'])

    def simulate(self, experiments: Sequence[Any], *, chunk_size: int | None = None) -> list[Any]:
        """The results of ``experiments``, in order, run as tasks (a drop-in for the core's ``simulate``)."""
        exps = list(experiments)
        if not exps:
            return []
        if self._client is None and not self.address and (chunk_size is None or chunk_size >= len(exps)):
            return simulate_chunk(ListPlan(exps, chunk_size=len(exps)), 0, serial=False)[1]
        size = chunk_size or max(1, -(-len(exps) // (2 * self.threads)))
        plan = ListPlan(exps, chunk_size=size)
        summaries = self.run(plan, range(-(-len(exps) // size)), None)
        return [r for s in summaries for r in s['results']]
