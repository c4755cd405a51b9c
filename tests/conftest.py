"""Shared fixtures: free loopback ports, unique fleet prefixes, hermetic Zenoh sessions;
and the ``processes`` marker, kept true by watching every test for process creation.

Every Zenoh session made here has multicast scouting off and explicit
``tcp/127.0.0.1:<port>`` endpoints, and is closed at teardown (an open session keeps
zenoh threads alive and hangs interpreter exit).
"""

from __future__ import annotations

import os
import sys
import uuid
from collections.abc import Callable, Generator, Iterator, Sequence
from typing import Any

import pytest
import zenoh

from rallypoint.runtime.ports import free_tcp_port, loopback_endpoint
from rallypoint.runtime.session import ZenohSettings, open_session

SettingsFactory = Callable[..., ZenohSettings]
SessionFactory = Callable[..., tuple[zenoh.Session, int]]

# Single-threaded BLAS in the test process and in every process it starts (they inherit
# it), set before any test module imports numpy: the suite runs on few shared cores, where
# OpenBLAS's spinning worker threads slow numpy-heavy work several-fold (measured at load
# 10 on 2 cores: bench/model_bench.py --quick 20 s with them, 4 s without). The launcher
# already gives fleet processes the same. A value the caller set wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


# ---------------------------------------------------------------- the processes marker

ALL = frozenset({"*"})
# The tests that start real OS processes (a fleet, the CLI, a probe interpreter, a linter,
# a browser): file -> test function names, ALL for every test of the file. They get the
# ``processes`` marker here, in one place, rather than in each file; ``make test-fast``
# leaves them out. A test not listed that starts a process fails (see _audit below), so
# the list cannot silently fall behind.
PROCESS_TESTS: dict[str, frozenset[str]] = {
    "test_bench_smoke.py": ALL,
    # The rest of the file runs the CLI in process (rallypoint.cli.main.main).
    "test_cli.py": frozenset(
        {
            "test_console_script_help_lists_every_subcommand",
            "test_process_bad_scenario_is_one_line_exit_2",
            "test_process_riccati_failure_prints_the_error_alone",
            "test_process_simulate_writes_its_pngs",
        }
    ),
    "test_dashboard_fleet.py": ALL,
    "test_dashboard_layout.py": frozenset(
        {
            "test_simulate_writes_reference_rrd_unless_told_not_to",
            "test_up_with_spawn_and_no_display_exits_2_with_one_line",
        }
    ),
    "test_fleet_garbage.py": ALL,
    "test_fleet_impairment.py": ALL,
    "test_fleet_lockstep.py": ALL,
    "test_fleet_realtime.py": ALL,
    "test_fleet_router.py": ALL,
    "test_fleet_pack.py": ALL,
    "test_stop_distribution_run.py": ALL,
    "test_fleet_packed_up.py": ALL,
    "test_law_plugins.py": frozenset(
        {
            "test_the_user_law_over_zenoh_in_lockstep_equals_the_reference",
            "test_each_example_law_over_zenoh_in_lockstep_equals_the_reference",
            "test_the_user_law_runs_in_realtime_over_zenoh",
            "test_a_law_that_fails_at_run_time_fails_the_run_in_one_line",
            "test_a_sweep_runs_the_user_law_and_its_shares_feel_the_loss",
        }
    ),
    "test_layers.py": frozenset(
        {"test_the_tree_keeps_the_layer_contract", "test_an_upward_import_breaks_the_contract"}
    ),
    "test_public_api.py": frozenset(
        {
            "test_every_public_module_imports_on_its_own",
            "test_a_vehicle_process_does_not_import_the_heavy_libraries",
        }
    ),
    "test_preflight.py": frozenset(
        {
            "test_a_hundred_thousand_vehicles_are_refused_before_anything_is_written",
            "test_check_cli_busy_port_fails_delay_warns_and_force_lets_it_through",
            "test_up_refuses_a_busy_port_before_writing_and_force_would_run",
            "test_design_prints_the_same_warnings",
            "test_sweep_refuses_before_writing_when_its_runs_folder_cannot_be_made",
        }
    ),
    "test_runs_cli.py": ALL,
    "test_runtime_procs.py": ALL,
    "test_scripted_faults.py": frozenset(
        {
            "test_a_scripted_kill_in_lockstep_gives_the_same_summary_twice",
            "test_a_scripted_hang_in_lockstep_changes_nothing_but_time",
            "test_a_scripted_restart_in_realtime_rejoins",
            "test_a_scripted_kill_under_continue_goes_on_without_it_as_the_reference_does",
            "test_continue_stops_the_run_where_the_n_minus_1_table_says_the_rest_is_split",
            "test_a_vehicle_killed_in_realtime_under_continue_leaves_a_fleet_that_converges",
            "test_a_hung_vehicle_under_continue_is_killed_by_pid_and_left_behind",
        }
    ),
    "test_staleness_aligned.py": frozenset(
        {"test_up_with_aligned_leader_follower_is_a_one_line_exit_2"}
    ),
    "test_supervision.py": ALL,
    "test_third_party_vehicle.py": frozenset(
        {"test_a_vehicle_written_from_the_docs_ends_the_run_where_rallypoints_own_does"}
    ),
    "test_supervisor.py": frozenset(
        {"test_a_process_found_stopped_when_its_token_goes_is_hung_at_once"}
    ),
    "test_fleet_aligned.py": ALL,
    "test_fleet_conflicts.py": ALL,
    "test_fleet_secure.py": ALL,
    "test_fleet_netns.py": ALL,
    "test_security_zenoh.py": ALL,
    "test_runtime_session.py": frozenset(
        {"test_sigkilled_child_token_vanishes", "test_hung_child_token_vanishes_after_its_lease"}
    ),
    "test_sweep.py": frozenset(
        {"test_up_runner_processes", "test_real_sweep_2x2", "test_real_sweep_ctrl_c"}
    ),
    "test_zenoh_threads.py": frozenset(
        {
            "test_fleet_processes_run_one_receive_worker",
            "test_zenoh_callbacks_keep_their_thread_state_between_samples",
        }
    ),
}
_SPAWN_EVENTS = frozenset(
    {"subprocess.Popen", "os.posix_spawn", "os.spawn", "os.fork", "os.forkpty", "os.system"}
)
# Helpers some libraries run for themselves on a fresh machine (matplotlib's font cache,
# ctypes.util.find_library): not the test starting a process.
_LIBRARY_PROBES = frozenset({"fc-list", "fc-match", "ldconfig", "gcc", "cc", "ld", "objdump"})
_SPAWNED = pytest.StashKey[list[str]]()
_running: list[pytest.Item] = []


def _program(event: str, args: tuple[Any, ...]) -> str:
    # subprocess.Popen: (executable, args, cwd, env); os.posix_spawn: (path, argv, env).
    # An audit hook must never raise (it would abort the spawn): anything else is the event.
    try:
        if event in ("subprocess.Popen", "os.posix_spawn"):
            argv = args[1]
            first = argv[0] if isinstance(argv, list | tuple) and argv else argv
            return os.path.basename(os.fsdecode(args[0] or first).split()[0])
    except (IndexError, TypeError, ValueError):
        pass
    return event


def _audit(event: str, args: tuple[Any, ...]) -> None:
    if event not in _SPAWN_EVENTS or not _running:
        return
    program = _program(event, args)
    if program not in _LIBRARY_PROBES:
        _running[-1].stash.setdefault(_SPAWNED, []).append(program)


sys.addaudithook(_audit)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    checked: set[str] = set()
    for item in items:
        names = PROCESS_TESTS.get(item.path.name)
        if names is None or item.path.parent.name != "tests":
            continue
        module = getattr(item, "module", None)
        if names is not ALL and item.path.name not in checked and module is not None:
            checked.add(item.path.name)
            stale = sorted(n for n in names if not hasattr(module, n))
            if stale:
                raise pytest.UsageError(f"PROCESS_TESTS[{item.path.name!r}] names no test: {stale}")
        if names is ALL or getattr(item, "originalname", item.name) in names:
            item.add_marker(pytest.mark.processes)


def _check_spawns(item: pytest.Item) -> None:
    spawned = item.stash.get(_SPAWNED, [])
    if spawned and item.get_closest_marker("processes") is None:
        item.stash[_SPAWNED] = []
        pytest.fail(
            f"{item.nodeid} started processes ({', '.join(sorted(set(spawned)))}) but is not "
            f"in PROCESS_TESTS in tests/conftest.py (make test-fast must start none)",
            pytrace=False,
        )


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(
    item: pytest.Item, nextitem: pytest.Item | None
) -> Generator[None, object, object]:
    _running.append(item)
    try:
        return (yield)
    finally:
        _running.pop()


# Checked after each phase (a module fixture starts its processes in the setup of the
# first test that uses it); a phase that failed anyway reports its own error first.
@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> Generator[None, object, object]:
    result = yield
    _check_spawns(item)
    return result


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Generator[None, object, object]:
    result = yield
    _check_spawns(item)
    return result


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(
    item: pytest.Item, nextitem: pytest.Item | None
) -> Generator[None, object, object]:
    result = yield
    _check_spawns(item)
    return result


# ---------------------------------------------------------------- fixtures


@pytest.fixture
def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free when the test started."""
    return free_tcp_port()


@pytest.fixture
def fleet_prefix() -> str:
    """A key prefix unique to this test, so concurrent tests never see each other's data."""
    return f"rallypoint/test-{uuid.uuid4().hex[:12]}"


@pytest.fixture
def zenoh_settings() -> SettingsFactory:
    """Factory: ``zenoh_settings(listen_port=None, connect_ports=(), **overrides)``.

    ``listen_port=None`` picks a free port (every test session listens on loopback,
    never on all interfaces); ``connect_ports`` become loopback connect endpoints.
    """

    def make(
        listen_port: int | None = None,
        connect_ports: Sequence[int] = (),
        **overrides: Any,
    ) -> ZenohSettings:
        port = free_tcp_port() if listen_port is None else listen_port
        fields: dict[str, Any] = {
            "mode": "peer",
            "listen": (loopback_endpoint(port),),
            "connect": tuple(loopback_endpoint(p) for p in connect_ports),
            "multicast_scouting": False,
        }
        fields.update(overrides)
        return ZenohSettings(**fields)

    return make


@pytest.fixture
def zenoh_session(zenoh_settings: SettingsFactory) -> Iterator[SessionFactory]:
    """Factory opening hermetic sessions, all closed at teardown.

    ``zenoh_session(listen_port=None, connect_ports=(), **overrides)`` returns
    ``(session, port)`` where ``port`` is the loopback port it listens on.
    """
    opened: list[zenoh.Session] = []

    def make(
        listen_port: int | None = None, connect_ports: Sequence[int] = (), **overrides: Any
    ) -> tuple[zenoh.Session, int]:
        port = free_tcp_port() if listen_port is None else listen_port
        session = open_session(zenoh_settings(port, connect_ports, **overrides))
        opened.append(session)
        return session, port

    yield make
    for session in reversed(opened):
        session.close()


@pytest.fixture(autouse=True)
def _stop_background_ups() -> Iterator[None]:
    """Background `up` runs (tests/live_up.py) a test left running: stopped by pid, reaped."""
    yield
    from tests.live_up import close_all

    close_all()
