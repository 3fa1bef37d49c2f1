"""gra_node and its tools as users run them from a terminal, one test per defect a user hit with the real ros2 tools:
Ctrl-C (SIGINT to the process group), integers for doubles, bad start-up values, read-only parameters, a default-QoS
publisher, a namespaced node with the shipped params file, input errors that are errors, on time, and parameter
changes that re-analyse only when the output changes."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from conftest import INSTALL, REPO, product_env
from node_harness import GRA_NODE, GraHarness, box_mesh, pose, table_and_boxes

pytestmark = pytest.mark.ros

LIB = INSTALL / "gra_ros" / "lib" / "gra_ros"
DEFAULT_SCENE = REPO / "config" / "scenes" / "default_tabletop.yaml"
TWO_BOXES = ("frame_id: world\nobjects:\n"
             "  - {id: table, primitive: {box: [1.0, 1.0, 0.05]}, obstacle: true, pose: {position: [0, 0, -0.025]}}\n"
             "  - {id: box, primitive: {box: [0.06, 0.06, 0.1]}, pose: {position: [0.1, 0, 0.05]}}\n")


def _env() -> dict:
    return product_env(PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")


def _start(args: list[str]) -> subprocess.Popen:
    """A process in a session of its own, as a terminal would start it (so SIGINT can go to its group)."""
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(),
                            start_new_session=True)


def _finish(p: subprocess.Popen, timeout: float) -> str:
    """The process's output once it exits; if it does not within ``timeout``, its whole group is killed (a process
    left behind would keep publishing into the next test on its domain) and the test fails with what it printed."""
    try:
        return p.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out = p.communicate()[0]
        pytest.fail(f"{p.args[0]} still running {timeout} s later (killed):\n{out[-2000:]}")


def _ctrl_c_during_cold_analysis(delay: float) -> tuple[int, float, str]:
    p = _start([str(GRA_NODE), "--ros-args", "-p", f"scene_file:={DEFAULT_SCENE}"])
    out = []
    while True:
        line = p.stdout.readline()
        out.append(line)
        if "ready" in line or not line:
            break
    time.sleep(delay)  # into the debounce or the cold analysis (8-13 s of it)
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    try:
        rest, _ = p.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()
        rest, _ = p.communicate()
        return -9, time.monotonic() - t0, "".join(out) + rest
    return p.returncode, time.monotonic() - t0, "".join(out) + rest


def test_ctrl_c_during_a_cold_analysis_exits_at_once_20_times(ros_domain) -> None:
    delays = [0.05 + 0.05 * (i % 10) for i in range(20)]  # from the debounce into the analysis
    with ThreadPoolExecutor(max_workers=4) as pool:  # four nodes at a time: the machine is busy, as in real use
        results = list(pool.map(_ctrl_c_during_cold_analysis, delays))
    # a Ctrl-C ends the node within a second as a rule (0.7-0.9 s median, 0.9-1.3 s at most over 20 on this
    # machine); four at a time beside the other test worker, on a slow hour, one took 2.02 s: a hang is what fails
    for rc, took, log in results:
        assert rc == 0 and took <= 3.0, f"rc {rc} after {took:.2f} s:\n{log[-2000:]}"
        assert "Traceback" not in log and "ERROR" not in log, log[-2000:]
    exits = sorted(took for _, took, _ in results)
    assert exits[len(exits) // 2] <= 1.5, exits


def test_ctrl_c_leaves_the_graph_at_once_and_keeps_every_log_line(tmp_path, ros_domain) -> None:
    """The node leaves without interpreter finalisation once ROS is down (``runtime.exit_now``), and so does its
    request process. Both must have left the ROS graph, not merely gone quiet until their lease expires (Fast
    DDS: 20 s; a node that skips its ROS shutdown stays listed: this fails then), and the log must be whole on
    the console (here on stdout into a file, as a launch file's log or a journal gets it) and in the ROS log
    file."""
    import rclpy

    console, log_dir = tmp_path / "console.log", tmp_path / "ros_log"
    env = product_env(PYTHONUNBUFFERED="1", RCUTILS_LOGGING_USE_STDOUT="1", ROS_LOG_DIR=str(log_dir))
    env.pop("RCUTILS_LOGGING_BUFFERED_STREAM", None)  # rcutils leaves stdout as the C library buffers it
    with open(console, "w") as out:
        p = subprocess.Popen([str(GRA_NODE)], stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        watcher = rclpy.create_node("graph_watcher", context=context)

        def names() -> set[str]:
            return {name for name, _ in watcher.get_node_names_and_namespaces()}

        def wait(predicate, timeout: float) -> bool:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                if predicate():
                    return True
                time.sleep(0.02)
            return False

        from gra_ros_interfaces.srv import SelectEndEffector

        client = watcher.create_client(SelectEndEffector, "/gra/select_end_effector")
        assert client.wait_for_service(timeout_sec=30.0), console.read_text()
        assert wait(lambda: {"gra", "_gra_requests"} <= names(), 10.0), names()
        os.killpg(p.pid, signal.SIGINT)
        assert p.wait(timeout=20) == 0, console.read_text()
        # a participant that leaves says so; one that only vanished would stay in the graph for its lease
        assert wait(lambda: not {"gra", "_gra_requests"} & names(), 5.0), names()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        rclpy.shutdown(context=context)
    text = console.read_text()
    assert "ready: frame 'world'" in text and "select_end_effector served at" in text, text
    files = list(log_dir.glob("*.log"))
    assert any("ready: frame 'world'" in f.read_text() for f in files), [f.name for f in files]


_HANGING_STOP = """
import sys, time
from rclpy.node import Node
from gra_ros import runtime

class Stuck(Node):
    def __init__(self):
        super().__init__("stuck")
        print("ready", flush=True)

    def stop(self, timeout):
        time.sleep(60)  # a stop that never comes back (a thread stuck in native code, a middleware call)
        return True

runtime.STOP_LIMIT_S = 1.0
sys.exit(runtime.run_node("stuck", Stuck, None))
"""


def test_a_stop_that_hangs_still_ends_the_process_and_says_where(tmp_path, ros_domain) -> None:
    """A real node whose stop never returns: the process still ends STOP_LIMIT_S after the Ctrl-C, with status 1
    and the stuck thread's stack (CI once saw a node still there 10 s after its Ctrl-C, and nothing said why)."""
    import sys

    script = tmp_path / "stuck.py"
    script.write_text(_HANGING_STOP)
    p = _start([sys.executable, str(script)])
    assert "ready" in p.stdout.readline()
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    out = _finish(p, 30)
    took = time.monotonic() - t0
    assert p.returncode == 1 and 0.9 <= took <= 10.0, (p.returncode, took, out)
    assert "Timeout" in out and "in stop" in out, out


_CRASH_IN_A_THREAD = """
import ctypes, sys, threading
from rclpy.node import Node
from gra_ros import runtime

def crash_in_native_code():
    ctypes.string_at(0)  # what a segfault inside a native library looks like to the process

class Crashing(Node):
    def __init__(self):
        super().__init__("crashing")
        threading.Timer(0.5, crash_in_native_code).start()

sys.exit(runtime.run_node("crashing", Crashing, None))
"""


def test_a_crash_in_native_code_says_where(tmp_path, ros_domain) -> None:
    """A real node whose thread crashes in native code dies of SIGSEGV, with every thread's Python stack on stderr
    (fresh-clone CI once saw a gra_node die of SIGSEGV, and its log said nothing more)."""
    import sys

    script = tmp_path / "crashing.py"
    script.write_text(_CRASH_IN_A_THREAD)
    p = _start([sys.executable, str(script)])
    out = _finish(p, 30)
    assert p.returncode == -signal.SIGSEGV, (p.returncode, out)
    assert "Segmentation fault" in out and "crash_in_native_code" in out and "spin" in out, out


@pytest.mark.parametrize(("tool", "after"), [("scene_publisher", 2.0), ("render_markers", 2.0),
                                             ("scene_publisher", 1.0)])
def test_tools_exit_quietly_on_ctrl_c(tmp_path, ros_domain, tool, after) -> None:
    """Ctrl-C ``after`` s from the start: running, or still importing (a Ctrl-C there used to be swallowed by
    trimesh's optional imports, and the tool ran on)."""
    scene = tmp_path / "two_boxes.yaml"
    scene.write_text(TWO_BOXES)
    args = [str(LIB / tool), str(scene)] if tool == "scene_publisher" else \
        [str(LIB / tool), "--output", str(tmp_path / "x.png"), "--timeout", "30"]
    p = _start(args)
    time.sleep(after)
    os.killpg(p.pid, signal.SIGINT)
    out = _finish(p, 30)  # quiet and complete, not fast: gra_node's own Ctrl-C speed is tested above
    assert p.returncode == 0 and "Traceback" not in out, out


@pytest.mark.parametrize(("args", "words"), [
    (["-p", "theta_deg:=500"], "theta_deg = 500.0 is outside [1, 180]"),
    (["-p", "n_samples:=abc"], "n_samples must be integer"),
    (["-p", "scene_file:=/no/such/scene.yaml"], "scene_file '/no/such/scene.yaml'"),
    (["-p", "frame_id:=''"], "frame_id must be a non-empty"),
    (["-p", "end_effector_files:=[/no/such/ee.yaml]"], "/no/such/ee.yaml: end-effector file not found"),
])
def test_bad_start_up_values_stop_the_node_with_one_clear_line(ros_domain, args, words) -> None:
    p = _start([str(GRA_NODE), "--ros-args", *args])
    out = _finish(p, 30)
    assert p.returncode == 2, out
    assert words in out and "Traceback" not in out, out


def _set(h: GraHarness, name: str, value):
    """Set one parameter the way `ros2 param set` does: the value typed as the command line reads it."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    v = ParameterValue()
    if isinstance(value, bool):
        v.type, v.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        v.type, v.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        v.type, v.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, list):
        v.type, v.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, value
    else:
        v.type, v.string_value = ParameterType.PARAMETER_STRING, value
    return _call(h, SetParameters, "/gra/set_parameters",
                 SetParameters.Request(parameters=[Parameter(name=name, value=v)])).results[0]


def _get(h: GraHarness, name: str, node: str = "/gra"):
    from rcl_interfaces.srv import GetParameters

    return _call(h, GetParameters, f"{node}/get_parameters", GetParameters.Request(names=[name])).values[0]


def _call(h: GraHarness, srv_type, name: str, request):
    client = h.node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=15), name
    future = client.call_async(request)
    end = time.monotonic() + 15
    while not future.done() and time.monotonic() < end:
        time.sleep(0.01)
    assert future.done(), name
    return future.result()


def test_integer_for_a_double_at_start_and_at_run_time(tmp_path, ros_domain) -> None:
    from rcl_interfaces.msg import ParameterType

    h = GraHarness(tmp_path, {"theta_deg": 20})  # `-p theta_deg:=20` crashed the node before
    try:
        value = _get(h, "theta_deg")
        assert value.type == ParameterType.PARAMETER_DOUBLE and value.double_value == 20.0
        result = _set(h, "theta_deg", 30)  # `ros2 param set /gra theta_deg 30`
        assert result.successful, result.reason
        value = _get(h, "theta_deg")
        assert value.type == ParameterType.PARAMETER_DOUBLE and value.double_value == 30.0
        refused = _set(h, "theta_deg", 500)  # out of range: refused for its value, not its type
        assert not refused.successful and "out of range" in refused.reason
        assert _get(h, "theta_deg").double_value == 30.0
        for name, value in [("frame_id", "map"), ("scene_file", str(DEFAULT_SCENE))]:
            result = _set(h, name, value)
            assert not result.successful and "read-only" in result.reason, (name, result.reason)
        assert _get(h, "frame_id").string_value == "world"
    finally:
        assert h.close() == 0


def test_a_default_qos_publisher_is_heard_and_latched_copies_are_applied_once(tmp_path, ros_domain) -> None:
    from gra_ros_interfaces.msg import ObjectMesh

    h = GraHarness(tmp_path)
    try:
        plain = h.node.create_publisher(ObjectMesh, "/objects", 10)  # what `ros2 topic pub /objects ...` creates
        deadline = time.monotonic() + 10
        while h.node.count_subscribers("/objects") < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        for oid, extents, p in [("table", [1.0, 1.0, 0.05], pose(z=-0.025)), ("a", [0.06, 0.06, 0.1], pose(z=0.05))]:
            msg = ObjectMesh(id=oid, operation=ObjectMesh.ADD, is_obstacle=oid == "table", mesh=box_mesh(extents),
                             has_initial_pose=True, initial_pose=p)
            msg.header.frame_id = "world"
            plain.publish(msg)
        h.wait_version_covering({"table", "a"})
        # the harness's latched publisher reaches both subscriptions: ADD then REMOVE must apply once each
        h.add("b", box_mesh([0.06, 0.06, 0.1]), pose(0.3, 0.0, 0.05))
        h.wait_version_covering({"table", "a", "b"})
        h.remove("b")
        h.wait_version_covering({"table", "a"})
        time.sleep(0.5)
        assert not any("unknown object" in e for e in h.errors), h.errors
    finally:
        assert h.close() == 0


def test_namespaced_node_takes_the_shipped_params_file(tmp_path, ros_domain) -> None:
    params = tmp_path / "gra.yaml"
    params.write_text((REPO / "config" / "gra.yaml").read_text().replace("theta_deg: 15.0", "theta_deg: 25.0"))
    from rcl_interfaces.srv import GetParameters

    h = GraHarness(tmp_path, namespace="/left", ros_args=["-r", "__ns:=/left", "--params-file", str(params)])
    try:
        value = _call(h, GetParameters, "/left/gra/get_parameters", GetParameters.Request(names=["theta_deg"]))
        assert value.values[0].double_value == 25.0
        table_and_boxes(h, {"a": (0.0, 0.0)})  # and it works there: inputs and outputs under /left
        assert h.wait_version_covering({"table", "a"}).surfaces
    finally:
        assert h.close() == 0


def test_input_errors_carry_errors_only_and_expiry_on_time(tmp_path, ros_domain) -> None:
    h = GraHarness(tmp_path, {"pending_pose_timeout_s": 1.0})
    try:
        table_and_boxes(h, {"a": (0.0, 0.0)})
        h.wait_version_covering({"table", "a"})
        h.move({"ghost": pose(0.1, 0.0, 0.05)})  # held for its mesh: no error yet
        time.sleep(0.5)
        assert not h.errors, h.errors
        took = h.wait_for(lambda: any("pose for 'ghost' dropped" in e for e in h.errors), 5, "the expiry")
        assert took < 2.0, took  # reported by the node's timer, without another pose message
    finally:
        assert h.close() == 0


def test_parameter_changes_reanalyse_only_when_the_output_changes(tmp_path, ros_domain) -> None:
    h = GraHarness(tmp_path)
    try:
        table_and_boxes(h, {"a": (0.0, 0.0)})
        before = h.wait_version_covering({"table", "a"})
        count = len(h.surfaces)
        assert _set(h, "end_effector_files", [""]).successful  # the same files again (e.g. `ros2 param load`)
        assert _set(h, "n_samples", 300).successful  # the service's budget: no new analysis
        time.sleep(1.5)
        assert len(h.surfaces) == count and "analysis" not in h.log().split("ready")[-1].split("scene_version")[-1]
        assert _set(h, "normal_tolerance_deg", 25.0).successful  # changes the output: a new scene_version
        h.wait_for(lambda: h.surfaces[-1].scene_version > before.scene_version, 30, "a new version")
        # a pose stream logs one summary line, not one INFO line per analysis
        for i in range(40):
            h.move({"a": pose(0.002 * (i + 1), 0.0, 0.05)})
            time.sleep(0.02)
        time.sleep(1.0)
        info = [line for line in h.log().splitlines() if "[INFO]" in line and "scene_version" in line]
        assert len(info) <= 3, info
        settled = h.surfaces[-1]
        assert _set(h, "rotations_per_assignment", 1).successful  # Alg. 2's speed / area knob: a new analysis
        h.wait_for(lambda: h.surfaces[-1].scene_version > settled.scene_version, 30, "a version with 1 rotation")
        assert sum(x.area for x in h.surfaces[-1].surfaces) <= sum(x.area for x in settled.surfaces) * (1 + 1e-9)
    finally:
        assert h.close() == 0


def test_render_markers_draws_scene_file_meshes_and_latched_objects(tmp_path, ros_domain) -> None:
    scene = tmp_path / "two_boxes.yaml"
    scene.write_text(TWO_BOXES)
    h = GraHarness(tmp_path, {"scene_file": str(scene)})
    try:
        h.wait_version_covering({"table", "box"})
        out = subprocess.run([str(LIB / "render_markers"), "--output", str(tmp_path / "a.png"), "--timeout", "30"],
                             capture_output=True, text=True, timeout=60, env=_env())
        assert out.returncode == 0 and "on 1 objects" in out.stdout, out.stdout + out.stderr  # drew no mesh before
        # objects published latched: one with an initial pose, one removed again (a latched REMOVE crashed it)
        h.add("posed", box_mesh([0.06, 0.06, 0.1]), pose(0.3, 0.0, 0.05))
        h.add("gone", box_mesh([0.06, 0.06, 0.1]), pose(-0.3, 0.0, 0.05))
        h.remove("gone")
        h.wait_version_covering({"table", "box", "posed"})
        out = subprocess.run([str(LIB / "render_markers"), "--output", str(tmp_path / "b.png"), "--timeout", "30"],
                             capture_output=True, text=True, timeout=60, env=_env())
        assert out.returncode == 0 and "on 2 objects" in out.stdout, out.stdout + out.stderr
        assert (tmp_path / "b.png").stat().st_size > 10000
    finally:
        assert h.close() == 0


_PROFILE_CHECK = """
import rclpy
rclpy.init()
node = rclpy.create_node("profile_check")
node.destroy_node()
rclpy.shutdown()
print("ok")
"""


def test_the_shipped_consumer_dds_profile_loads(tmp_path, ros_domain) -> None:
    """config/dds/prompt_rediscovery.xml (installed) is a Fast DDS profile rmw_fastrtps reads without an error; a
    copy with one bad value makes the same check fail (Fast DDS prints XMLPARSER errors on stdout and goes on)."""
    import sys

    shipped = INSTALL / "gra_ros" / "share" / "gra_ros" / "config" / "dds" / "prompt_rediscovery.xml"
    broken = tmp_path / "broken.xml"
    broken.write_text(shipped.read_text().replace("<nanosec>250000000</nanosec>", "<nanosec>a quarter</nanosec>"))
    outputs = {}
    for name, profile in (("shipped", shipped), ("broken", broken)):
        env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile), RMW_IMPLEMENTATION="rmw_fastrtps_cpp")
        done = subprocess.run([sys.executable, "-c", _PROFILE_CHECK], env=env, capture_output=True, text=True,
                              timeout=60)
        outputs[name] = (done.returncode, done.stdout + done.stderr)
    assert outputs["shipped"][0] == 0 and outputs["shipped"][1].strip() == "ok", outputs["shipped"]
    assert outputs["broken"][0] == 0 and "XMLPARSER" in outputs["broken"][1], outputs["broken"]
