"""What the hardware-facing nodes load: importing the policy node or the controller node (each in a
fresh interpreter) loads no simulator (regolith_sim, MuJoCo, Warp, trimesh), and the controller's
core no regolith_sim either: a controller on a real arm must not drag the particle simulator in.
And no import cycles among the modules of the packages below the simulator."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("regolith_sim", "warp", "mujoco", "trimesh")

MODULES = {  # module -> what it must not load (besides HEAVY)
    "regolith_policy.nodes.policy": ("torch",),  # torch only for a dreamer agent, when it is built
    "regolith_policy.nodes.parameters": ("torch", "rclpy"),
    "regolith_osc_controller.nodes.controller": ("torch",),
    "regolith_osc_controller.nodes.parameters": ("torch", "rclpy", "pinocchio"),
    "regolith_osc_controller.osc": ("torch", "rclpy"),
    "regolith_osc_controller.session": ("torch", "rclpy"),
    "regolith_osc_controller.config": ("torch", "rclpy", "pinocchio"),
    "regolith_policy.agents": ("torch", "rclpy"),
    # the nodes' message translations: message types, no rclpy (tests/test_node_messages.py runs without DDS)
    "regolith_policy.nodes.messages": ("torch", "rclpy"),
    "regolith_osc_controller.nodes.messages": ("torch", "rclpy"),
    "regolith_ros.parameters": ("rclpy", "numpy"),  # the launcher checks a graph's parameters with it
}

CHECK = textwrap.dedent("""
    import importlib, json, sys
    importlib.import_module(sys.argv[1])
    print(json.dumps(sorted({m.split(".")[0] for m in sys.modules})))
""")


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_loads_no_simulator(module):
    import json
    out = subprocess.run([sys.executable, "-c", CHECK, module], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    loaded = set(json.loads(out.stdout.splitlines()[-1]))
    assert not loaded & {*HEAVY, *MODULES[module]}, f"{module} loads {sorted(loaded & {*HEAVY, *MODULES[module]})}"


# packages whose modules must not import each other in a loop (imports inside functions count: a
# loop through a lazy import is still a loop a reader has to untangle). regolith_policy.dreamer is
# checked on its own by its owners' tests once its config -> agent loop is gone.
CYCLE_FREE = {"regolith_contract": REPO / "regolith_contract", "regolith_ros": REPO / "regolith_ros",
              "regolith_osc_controller": REPO / "regolith_osc_controller",
              "regolith_policy": REPO / "regolith_policy"}
SKIP = ("regolith_policy.dreamer.",)


def _module_graph() -> dict[str, set[str]]:
    modules = {}
    for package, root in CYCLE_FREE.items():
        for path in (root / package).rglob("*.py"):
            name = ".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
            modules[name] = path
    graph = {}
    for name, path in modules.items():
        if name.startswith(SKIP):
            continue
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                candidates = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                candidates = [a.name for a in node.names]
            else:
                continue
            targets |= {c for c in candidates if c in modules and not c.startswith(SKIP) and c != name}
        graph[name] = targets
    return graph


def test_no_import_cycles():
    graph = _module_graph()
    assert "regolith_policy.agents" in graph and "regolith_policy.dreamer_agent" in graph
    state, stack, cycles = {}, [], []

    def visit(module):
        state[module] = "open"
        stack.append(module)
        for target in sorted(graph.get(module, ())):
            if state.get(target) == "open":
                cycles.append(stack[stack.index(target):] + [target])
            elif target not in state:
                visit(target)
        stack.pop()
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)
