"""POST/GET /runs/{id}/trajectory: one movement of a run's arm simulated with the real level-0 model.

A real SQLite store (migrated file in tmp_path) behind the real app on uvicorn (tests/conftest.py: live_server); runs are completed through the
store's queue calls (as a worker would), an nn run with the weights of a known NetworkState. Every
answer is compared with calling the science directly: Simulator, Arm, run_haea, the networks.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from motionlearn.arm.kinematics import Arm
from motionlearn.search.fitness import ReachProblem, fitness_terms
from motionlearn.search.haea import run_haea
from motionlearn.study.experiment import execute_run, plan
from motionlearn.core.results import RunResult
from motionlearn.arm.sim import Simulator
from motionlearn.core.spec import ExperimentSpec
from services.settings import Settings
from services.store.sqlalchemy_store import SqlAlchemyStore

HAEA_SPEC = {"protocol": "haea-grid", "runs": 1, "seed": 3}  # 3 DOF, 6 cells
SOLVED_SPEC = {"protocol": "haea-robots", "runs": 1, "seed": 9, "set": {"targets.count": 4}}  # 2, 3, 4 DOF
PATH_SPEC = {"protocol": "level2-sequence", "runs": 1, "seed": 4, "set": {"sequence.waypoints": 3}}
NN_SPEC = {
    "protocol": "nn-independent",
    "runs": 1,
    "seed": 5,
    "set": {"robot.joints": 2, "training.size": 3, "training.test_targets": 4},
}


def _complete(store, result_for) -> list[str]:
    done = []
    while (claim := store.claim_run("test-worker", 30.0)) is not None:
        store.complete_run(claim, result_for(claim), 0.01)
        done.append(claim.run_id)
    return done


def _complete_for_real(store, spec) -> tuple[list[str], dict]:
    """Create the experiment and complete its runs with the protocol's own results: (run ids, results by id)."""
    store.create_experiment(spec, len(plan(spec)))
    results = {}

    def real_result(claim):
        results[claim.run_id] = execute_run(spec, claim.cell_index, claim.run_index)
        return results[claim.run_id]

    return _complete(store, real_result), results


@pytest.fixture(scope="module")
def env(tmp_path_factory, migrated_db, live_server):
    """The app on a store holding a finished haea-grid experiment and a finished nn-independent run."""
    folder = tmp_path_factory.mktemp("traj")
    shutil.copy(migrated_db, folder / "motionlearn.sqlite")
    settings = Settings(data_dir=folder)
    store = SqlAlchemyStore(settings.db_url)

    haea_spec = ExperimentSpec.model_validate(HAEA_SPEC)
    haea_info, _ = store.create_experiment(haea_spec, len(plan(haea_spec)))
    haea_runs = _complete(store, lambda c: RunResult(metrics={"best_fitness": -0.1}))

    from motionlearn.learning.nn import NetworkState
    from motionlearn.learning.training import weights_bytes

    nn_spec = ExperimentSpec.model_validate(NN_SPEC)
    nn_cells = plan(nn_spec)
    assert len(nn_cells) == 1 and nn_cells[0].config.robot.joints == 2
    nn_cfg = nn_cells[0].config
    state = NetworkState.init(np.random.default_rng(11), 2, nn_cfg.network)
    weights = weights_bytes(state)
    nn_info, _ = store.create_experiment(nn_spec, 1)
    nn_runs = _complete(store, lambda c: RunResult(metrics={"DT_m": 1.0}, artifacts={"weights": weights}))

    # a real HAEA run (the protocol's own result, with its records.best answers)
    solved_spec = ExperimentSpec.model_validate(SOLVED_SPEC)
    solved_runs, solved = _complete_for_real(store, solved_spec)
    # a real level2-sequence run: its records.path movements start where the last one ended
    path_spec = ExperimentSpec.model_validate(PATH_SPEC)
    path_runs, paths = _complete_for_real(store, path_spec)

    with live_server(settings, store) as server:
        yield {
            "solved_run": solved_runs[0],  # cell 0: 2 DOF
            "solved_result": solved[solved_runs[0]],
            "solved_cfg": plan(solved_spec)[0].config,
            "client": server.http,
            "haea_run": haea_runs[0],
            "haea_cfg": plan(haea_spec)[0].config,
            "haea_runs": haea_runs,
            "haea_spec": haea_spec,
            "nn_run": nn_runs[0],
            "nn_cfg": nn_cfg,
            "nn_state": state,
            "settings": settings,
            "path_run": path_runs[0],  # cell 0: 2 DOF, the line
            "path_result": paths[path_runs[0]],
            "path_cfg": plan(path_spec)[0].config,
        }
    store.close()


def post(env, run_id, body, **kw):
    return env["client"].post(f"/runs/{run_id}/trajectory", json=body, **kw)


# ------------------------------------------------------------------ equal to the science


def test_commands_equal_the_simulator_step_for_step(env):
    cfg = env["haea_cfg"]
    commands = [30.0, -45.5, 120.0]
    res = post(env, env["haea_run"], {"commands": commands, "frames": 2000})
    assert res.status_code == 200, res.text
    body = res.json()

    sim = Simulator.from_config(cfg)
    arm = Arm.from_spec(cfg.robot)
    ref = np.asarray(commands) / cfg.robot.joint_limit
    direct = sim.trajectories(ref)
    assert body["source"] == "commands" and body["joints"] == 3
    assert body["steps"] == sim.steps == 400 and len(body["t"]) == 401
    assert body["step_index"] == list(range(401))
    assert body["t"] == direct["t"].tolist()
    assert body["y"] == direct["y"].tolist()
    assert body["u"] == direct["u"].tolist()
    assert body["reference"] == ref.tolist() and body["commands_deg"] == commands
    angles = direct["y"] * cfg.robot.joint_limit
    assert body["angles_deg"] == angles.tolist()
    assert body["joint_positions"] == arm.joint_positions(angles).tolist()
    # the final pose is the simulator's final answer (the same arithmetic as final_angles, bit for bit)
    assert body["final_angles_deg"] == sim.final_angles(np.asarray(commands)).tolist()
    assert body["end_point"] == arm.forward(sim.final_angles(np.asarray(commands))).tolist()
    assert body["link_lengths"] == [80.0, 80.0, 80.0] and body["reach"] == 240.0 and body["joint_limit"] == 120.0
    assert body["target"] is None and body["d_T"] is None and body["fitness"] is None
    assert len(body["settling_time"]) == 3 and all(s is None or 0 <= s <= 4 for s in body["settling_time"])


def test_downsampled_to_at_most_frames_with_first_and_last(env):
    cfg = env["haea_cfg"]
    commands = [10.0, 20.0, -30.0]
    full = post(env, env["haea_run"], {"commands": commands, "frames": 2000}).json()
    body = post(env, env["haea_run"], {"commands": commands}).json()  # default: 200 frames
    idx = body["step_index"]
    assert len(idx) <= 200 and idx[0] == 0 and idx[-1] == 400 and idx == sorted(set(idx))
    assert len(body["t"]) == len(body["y"]) == len(body["joint_positions"]) == len(idx)
    assert body["y"] == [full["y"][i] for i in idx] and body["t"] == [full["t"][i] for i in idx]
    assert body["end_point"] == full["end_point"] and body["joint_positions"][-1] == full["joint_positions"][-1]
    small = post(env, env["haea_run"], {"commands": commands, "frames": 5}).json()
    assert small["step_index"] == [0, 100, 200, 300, 400]
    assert Simulator.from_config(cfg).steps == 400


def test_target_without_networks_runs_one_haea_search_with_the_run_config(env):
    cfg = env["haea_cfg"]
    target = [120.0, 80.0]
    body = post(env, env["haea_run"], {"target": target, "seed": 4}).json()
    assert body["source"] == "haea" and body["target"] == target
    problem = ReachProblem(cfg, np.asarray(target))
    result = run_haea(problem, cfg.haea, np.random.default_rng(4))
    details = problem.details(np.asarray(result.best_genome, dtype=np.uint8)[None, :])
    assert body["commands_deg"] == np.asarray(details["commands"]).reshape(-1).tolist()
    assert body["haea"]["generations"] == result.generations and body["haea"]["seed"] == 4
    assert body["d_T"] == pytest.approx(float(np.asarray(details["d_T"])[0]), abs=0, rel=0)
    assert body["fitness"] == pytest.approx(result.best_fitness, rel=0, abs=0)
    # the same request, the same answer
    assert post(env, env["haea_run"], {"target": target, "seed": 4}).json() == body


def test_another_cell_uses_its_own_config(env):
    """Cells differ in haea.bits (8 or 5): the HAEA answer decodes on that cell's grid."""
    cells = plan(env["haea_spec"])
    for run_id in env["haea_runs"][:2]:
        cell = int(run_id.split("-c")[1].split("-")[0])
        bits = cells[cell].config.haea.bits
        body = post(env, run_id, {"target": [100.0, -60.0]}).json()
        step = 240.0 / (2**bits - 1)
        assert body["cell_index"] == cell
        assert all(abs((c + 120.0) / step - round((c + 120.0) / step)) < 1e-9 for c in body["commands_deg"])


def test_networks_predict_clip_and_simulate(env):
    from motionlearn.learning.training import _network_commands, evaluate_networks

    cfg, state = env["nn_cfg"], env["nn_state"]
    arm = Arm.from_spec(cfg.robot)
    target = [60.0, 70.0]
    res = post(env, env["nn_run"], {"target": target})
    assert res.status_code == 200, res.text
    body = res.json()
    assert body["source"] == "networks" and body["joints"] == 2 and body["haea"] is None
    expected = _network_commands(state, arm, np.asarray([target]))[0]
    assert body["commands_deg"] == expected.tolist()
    assert all(abs(c) <= 120.0 for c in body["commands_deg"])
    tested = evaluate_networks(state, cfg, np.asarray([target]))
    assert body["final_angles_deg"] == tested["achieved"][0].tolist()
    assert body["d_T"] == float(tested["d_T"][0]) and body["fitness"] == float(tested["fitness"][0])
    # the run also accepts commands, and an explicit HAEA search
    assert post(env, env["nn_run"], {"commands": [5.0, -5.0]}).json()["source"] == "commands"
    assert post(env, env["nn_run"], {"target": target, "solver": "haea"}).json()["source"] == "haea"


def test_commands_measured_against_a_target(env):
    cfg = env["haea_cfg"]
    arm = Arm.from_spec(cfg.robot)
    commands, target = [20.0, 40.0, -10.0], [150.0, 90.0]
    body = post(env, env["haea_run"], {"commands": commands, "target": target}).json()
    assert body["source"] == "commands" and body["commands_deg"] == commands and body["target"] == target
    achieved = Simulator.from_config(cfg).final_angles(np.asarray(commands))
    terms = fitness_terms(np.asarray(commands), achieved, np.asarray(target), arm, cfg.fitness.alpha)
    assert body["d_T"] == float(terms["d_T"]) and body["fitness"] == float(terms["fitness"])


def test_get_equals_post(env):
    run = env["haea_run"]
    got = env["client"].get(f"/runs/{run}/trajectory", params={"commands": "10,-20,30", "frames": 50})
    posted = post(env, run, {"commands": [10, -20, 30], "frames": 50})
    assert got.status_code == 200 and got.json() == posted.json()
    got = env["client"].get(f"/runs/{run}/trajectory?target=100,20&seed=2")
    assert got.status_code == 200 and got.json() == post(env, run, {"target": [100, 20], "seed": 2}).json()


def test_home_and_random(env):
    run = env["haea_run"]
    home = env["client"].post(f"/runs/{run}/trajectory").json()  # no body: stay home
    assert home["source"] == "home" and home["commands_deg"] == [0.0, 0.0, 0.0]
    assert all(p == [[0.0, 0.0], [80.0, 0.0], [160.0, 0.0], [240.0, 0.0]] for p in home["joint_positions"])
    assert post(env, run, {}).json() == home
    a = post(env, run, {"random": True, "seed": 9}).json()
    b = post(env, run, {"random": True, "seed": 9}).json()
    assert a == b and a["source"] == "haea" and np.hypot(*a["target"]) <= 240.0


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "body, field, needle",
    [
        ({"commands": [1.0, 2.0]}, "commands", "robot.joints = 3"),
        ({"commands": [1.0, 2.0, 3.0, 4.0]}, "commands", "has 4 values"),
        ({"commands": [0.0, 120.5, 0.0]}, "commands.1", "outside the joint range"),
        ({"commands": [0.0, 0.0, -200.0]}, "commands.2", "greater than or equal to -180"),  # the schema's bound
        ({"commands": [0.0, "x", 0.0]}, "commands.1", "valid number"),
        ({"target": [1.0]}, "target.1", "Field required"),
        ({"target": [1000.0, 0.0]}, "target", "beyond the vision distance"),
        ({"random": True, "target": [1.0, 2.0]}, "random", "without target"),
        ({"random": True, "commands": [0.0, 0.0, 0.0]}, "random", "without commands"),
        ({"commands": [0.0, 0.0, 0.0], "target": [500.0, 0.0]}, "target", "beyond the vision distance"),
        ({"frames": 1}, "frames", "greater than or equal to 2"),
        ({"solver": "magic", "target": [1.0, 1.0]}, "solver", ""),
        ({"bogus": 1}, "bogus", "Extra inputs"),
    ],
)
def test_422_names_the_field(env, body, field, needle):
    res = post(env, env["haea_run"], body)
    assert res.status_code == 422, res.text
    problems = res.json()["detail"]
    assert any(p["field"] == field and needle in p["msg"] for p in problems), problems


@pytest.mark.parametrize(
    "raw, field",
    [
        ('{"target": [NaN, 1]}', "target.0"),
        ('{"target": [1, Infinity]}', "target.1"),
        ('{"commands": [0, NaN, 0]}', "commands.1"),
    ],
)
def test_422_for_non_finite_numbers(env, raw, field):
    res = env["client"].post(
        f"/runs/{env['haea_run']}/trajectory", content=raw, headers={"Content-Type": "application/json"}
    )
    assert res.status_code == 422, res.text
    assert field in [p["field"] for p in res.json()["detail"]]


@pytest.mark.parametrize(
    "query, field",
    [
        ("target=a,b", "target"),
        ("target=1,2,3", "target"),
        ("target=nan,1", "target"),
        ("commands=1,inf,2", "commands"),  # not of the documented pattern
        ("commands=1,2", "commands"),
        ("frames=0", "frames"),
    ],
)
def test_get_422_names_the_field(env, query, field):
    res = env["client"].get(f"/runs/{env['haea_run']}/trajectory?{query}")
    assert res.status_code == 422, res.text
    assert field in [p["field"] for p in res.json()["detail"]], res.json()


def test_a_search_too_large_for_one_request_is_refused(env, monkeypatch):
    monkeypatch.setattr(env["settings"], "max_search_evaluations", 100)  # the limit is a Settings field
    res = post(env, env["haea_run"], {"target": [100.0, 0.0]})
    assert res.status_code == 422 and res.json()["detail"][0]["field"] == "solver"
    assert post(env, env["haea_run"], {"commands": [0.0, 0.0, 0.0]}).status_code == 200


def test_404_for_an_unknown_run(env):
    unknown = "0123456789ab-c0-r0"  # well formed (an id of another form is a 404 that does not echo it)
    for res in (
        post(env, unknown, {"commands": [0, 0, 0]}),
        env["client"].get(f"/runs/{unknown}/trajectory?commands=0,0,0"),
    ):
        assert res.status_code == 404 and unknown in json.dumps(res.json())


def test_a_haea_run_replays_its_own_answers(env):
    """A target the run solved is reached with the run's recorded commands (records.best), not a new search."""
    answers = env["solved_result"].records["best"]
    assert len(answers) >= 2
    cfg = env["solved_cfg"]
    for answer in answers:
        body = post(env, env["solved_run"], {"target": [answer["x"], answer["y"]]}).json()
        assert body["source"] == "record" and body["commands_deg"] == answer["commands_deg"]
        assert body["haea"]["generations"] == answer["generations"] and body["haea"]["seed"] is None
        assert body["haea"]["best_fitness"] == answer["best_fitness"]
        assert body["haea"]["reached_f_min"] == (answer["best_fitness"] > cfg.haea.f_min)
        assert abs(body["d_T"] - answer["distance"]) < 1e-9  # the full simulation ends where the run's table said
    first = [answers[0]["x"], answers[0]["y"]]
    assert post(env, env["solved_run"], {"target": first, "solver": "record"}).json()["source"] == "record"
    # elsewhere, or when asked: a fresh search with the run's parameters
    fresh = post(env, env["solved_run"], {"target": first, "solver": "haea"}).json()
    assert fresh["source"] == "haea" and fresh["haea"]["seed"] == 0
    assert post(env, env["solved_run"], {"target": [10.0, 10.0]}).json()["source"] == "haea"
    res = post(env, env["solved_run"], {"target": [10.0, 10.0], "solver": "record"})
    assert res.status_code == 409 and "recorded no answer" in res.json()["detail"]


def test_409_networks_for_a_run_without_them(env):
    res = post(env, env["haea_run"], {"target": [100.0, 0.0], "solver": "networks"})
    assert res.status_code == 409 and "no trained networks" in res.json()["detail"]


def test_openapi_documents_the_endpoint(env):
    paths = env["client"].get("/openapi.json").json()["paths"]
    assert {"get", "post"} <= set(paths["/runs/{run_id}/trajectory"])
    assert "/" not in paths and "/ui" not in paths  # the dashboard is not part of the API's schema


# ------------------------------------------------------------------ level 2: movements from a pose


def test_a_recorded_path_replays_movement_by_movement(env):
    """Each records.path row, replayed with its commands from its start pose, ends exactly at the angles the run
    recorded; the next row starts there."""
    rows = env["path_result"].records["path"]
    assert len(rows) == 3 and rows[0]["start_deg"] == [0.0, 0.0]
    for row in rows:
        res = post(
            env,
            env["path_run"],
            {
                "commands": row["commands_deg"],
                "start_deg": row["start_deg"],
                "target": [row["x"], row["y"]],
                "frames": 2,
            },
        )
        assert res.status_code == 200, res.text
        body = res.json()
        assert body["start_deg"] == row["start_deg"] and body["final_angles_deg"] == row["achieved_deg"]
        assert body["d_T"] == row["distance"]
        assert body["angles_deg"][0] == pytest.approx(row["start_deg"], abs=1e-9)  # it starts at rest there
    got = env["client"].get(
        f"/runs/{env['path_run']}/trajectory",
        params={
            "commands": ",".join(map(str, rows[1]["commands_deg"])),
            "start": ",".join(map(str, rows[1]["start_deg"])),
            "frames": 2,
        },
    )
    assert got.status_code == 200 and got.json()["final_angles_deg"] == rows[1]["achieved_deg"]


def test_a_search_from_a_pose_is_the_science(env):
    cfg, start, target = env["path_cfg"], [40.0, -70.0], [60.0, 110.0]
    res = post(env, env["path_run"], {"target": target, "start_deg": start, "seed": 6, "frames": 2})
    assert res.status_code == 200, res.text
    problem = ReachProblem(cfg, np.array(target), start_deg=np.array(start))
    result = run_haea(problem, cfg.haea, np.random.default_rng(6))
    d = problem.details(result.best_genome[None, :])
    assert res.json()["source"] == "haea" and res.json()["commands_deg"] == d["commands"][0].tolist()
    assert res.json()["final_angles_deg"] == d["achieved"][0].tolist()


@pytest.mark.parametrize(
    "body, field",
    [
        ({"commands": [0.0, 0.0], "start_deg": [0.0]}, "start_deg"),
        ({"commands": [0.0, 0.0], "start_deg": [0.0, 200.0]}, "start_deg.1"),
        ({"target": [60.0, 110.0], "start_deg": [0.0, 10.0], "solver": "record"}, "solver"),
    ],
)
def test_a_bad_start_pose_is_named(env, body, field):
    res = post(env, env["path_run"], body)
    assert res.status_code == 422, res.text
    assert field in [p["field"] for p in res.json()["detail"]], res.json()
