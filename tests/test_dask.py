"""The normal-equation accumulation as Dask tasks on a local cluster equals the single-process run."""

import numpy as np
import psutil
import pytest

from reconstruct.bases import make_basis
from reconstruct.distributed import (
    accumulate_dask,
    accumulate_dask_folds,
    dask_client,
    scheduler_security,
)
from reconstruct.envmap import PointLights
from reconstruct.multiframe import Frame, accumulate, accumulate_folds, fit_frames
from reconstruct.render import render_sphere_normals
from reconstruct.system import assemble
from rig.errors import ConfigError

BASIS = make_basis("halfdiff", n_theta_h=8, n_theta_d=2, n_phi_d=1)


class ArraySource:
    """A lazy `FrameSource`: frame i is built on demand (on the worker that needs it)."""

    def __init__(self, n, seed=0):
        self.n, self.seed = n, seed

    def __len__(self):
        return self.n

    def load(self, i):
        rng = np.random.default_rng([self.seed, i])
        nm = render_sphere_normals(12)
        normals = nm[np.linalg.norm(nm, axis=2) > 0.5]
        d = rng.normal(size=3)
        d[1] = abs(d[1])
        lights = PointLights(d[None], rng.uniform(0.5, 2.0, size=(1, 3)))
        x = rng.uniform(0, 0.3, size=BASIS.n_functions)
        pixels = (assemble(BASIS, normals, None, lights) @ x).T
        noisy = pixels * (1 + 0.01 * rng.normal(size=pixels.shape))
        return Frame(noisy, normals, lights, weight=1 + i % 3, name=f"f{i}")


@pytest.fixture(scope="module")
def client():
    # two workers through the real scheduler; threads (processes=False) keep the test fast
    with dask_client(n_workers=2, processes=False) as c:
        yield c


def relative(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


def test_dask_accumulation_equals_single_process(client):
    source = ArraySource(11)
    frames = [source.load(i) for i in range(len(source))]
    local = accumulate(frames, BASIS, batch_size=2)
    on_dask = accumulate_dask(frames, BASIS, client=client, batch_size=2)
    lazy = accumulate_dask(source, BASIS, client=client, batch_size=2)
    for result in (on_dask, lazy):
        assert result.n_frames == 11 and result.n_rows == local.n_rows
        assert relative(result.ata, local.ata) <= 1e-10
        assert relative(result.atb, local.atb) <= 1e-10
        assert relative(result.btb, local.btb) <= 1e-10


def test_dask_folds_equal_single_process(client):
    source = ArraySource(9, seed=1)
    local = accumulate_folds(source, BASIS, n_folds=4, batch_size=4)
    seen = []
    on_dask = accumulate_dask_folds(
        source, BASIS, client=client, n_folds=4, batch_size=4, progress=lambda d, n: seen.append(d)
    )
    assert sorted(seen) == seen and seen[-1] == 9
    for a, b in zip(on_dask.folds, local.folds, strict=True):
        assert a.n_rows == b.n_rows
        assert relative(a.ata, b.ata) <= 1e-10


def test_fit_on_dask_equals_single_process_fit(client):
    source = ArraySource(8, seed=2)
    kw = {"lam": "auto", "tol": 1e-8, "batch_size": 3, "n_folds": 4}
    local = fit_frames(source, BASIS, mode="streamed", **kw)
    on_dask = fit_frames(source, BASIS, client=client, **kw)
    assert on_dask.choice.mode == "streamed" and on_dask.choice.extra["engine"] == "dask"
    assert "Dask" in on_dask.choice.reason
    assert on_dask.lambda_fraction == local.lambda_fraction
    assert relative(on_dask.coefficients, local.coefficients) <= 1e-10
    with pytest.raises(ConfigError, match="stacked"):
        fit_frames(source, BASIS, client=client, mode="stacked")


def _listening(procs):
    """(ip, port) of every listening TCP socket of ``procs``."""
    out = set()
    for proc in procs:
        for conn in proc.net_connections(kind="inet"):
            if conn.status == psutil.CONN_LISTEN:
                out.add((conn.laddr.ip, conn.laddr.port))
    return out


def test_local_cluster_listens_on_loopback_only_and_has_no_dashboard():
    me = psutil.Process()
    before = _listening([me])
    with dask_client(n_workers=1, processes=False) as c:
        opened = _listening([me]) - before
        assert opened and {ip for ip, _ in opened} == {"127.0.0.1"}, opened
        assert _status_page(c) == 404  # no dashboard route
    assert _listening([me]) == before
    with dask_client(n_workers=1, processes=False, dashboard="127.0.0.1:0") as c:
        assert _status_page(c) == 200  # the dashboard (or Dask's "install bokeh" page) when asked


def _status_page(client) -> int:
    import urllib.error
    import urllib.request

    port = client.scheduler_info()["services"]["dashboard"]  # Dask's HTTP server, always there
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_remote_scheduler_security(tmp_path, caplog):
    import dask

    # plain tcp:// to another machine is warned about; on this machine it is not
    caplog.set_level("WARNING", logger="reconstruct.distributed")
    assert scheduler_security("tcp://127.0.0.1:8786") is None
    assert not caplog.records
    assert scheduler_security("tcp://10.20.30.40:8786") is None
    assert "neither encrypted nor authenticated" in caplog.text and "tls://" in caplog.text
    # tls:// takes the Dask security configuration, and refuses to go on without a CA
    with dask.config.set({"distributed.comm.tls.ca-file": None}):
        with pytest.raises(ConfigError, match=r"tls:// needs the Dask security configuration"):
            scheduler_security("tls://10.20.30.40:8786")
    ca, cert, key = (tmp_path / n for n in ("ca.pem", "client.pem", "client.key"))
    tls = {"ca-file": ca, "client.cert": cert, "client.key": key}
    with dask.config.set({f"distributed.comm.tls.{k}": str(v) for k, v in tls.items()}):
        security = scheduler_security("tls://10.20.30.40:8786")
    assert (security.tls_ca_file, security.tls_client_cert, security.tls_client_key) == (
        str(ca), str(cert), str(key),
    )  # fmt: skip


def test_bad_scheduler_address():
    with pytest.raises(ConfigError, match="expected tls://host:port"), dask_client("nowhere"):
        pass
    with pytest.raises(ConfigError, match="expected tls://host:port"), dask_client("http://x:1"):
        pass
    with pytest.raises(ConfigError, match="workers"), dask_client(n_workers=0):
        pass


@pytest.mark.slow
def test_process_cluster_equals_single_process():
    """Worker processes (the default LocalCluster): frames and basis are pickled to them."""
    source = ArraySource(6, seed=3)
    frames = [source.load(i) for i in range(len(source))]
    local = accumulate(frames, BASIS, batch_size=2)
    with dask_client(n_workers=2) as c:
        workers = psutil.Process().children(recursive=True)
        assert workers and {ip for ip, _ in _listening([psutil.Process(), *workers])} == {
            "127.0.0.1"
        }  # nothing of the cluster listens beyond this machine
        on_dask = accumulate_dask(frames, BASIS, client=c, batch_size=2)
    assert relative(on_dask.ata, local.ata) <= 1e-10
    assert relative(on_dask.atb, local.atb) <= 1e-10
