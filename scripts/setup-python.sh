#!/usr/bin/env bash
# Creates the Python venv for girl-envs' gymnasium bridge (feature `gymnasium`) at .venv in the
# repository root, with every package pinned (DESIGN.md: unpinned installs break Meta-World),
# and installs the apt packages MuJoCo needs for headless rendering (EGL, with OSMesa as the
# fallback that works on CPU-only machines). Idempotent and quiet: a second run only checks.
# With --with-sac it then also installs scripts/requirements-sac.txt (stable-baselines3 and torch,
# for the reference learner scripts/sac_peer.py) into the same venv, with the pins below as
# constraints so that no main pin moves; skipped when stable_baselines3 and torch already import
# at their pinned versions. Without the flag nothing of it is installed or checked.
#
#   bash scripts/setup-python.sh            # then: export VIRTUAL_ENV=$PWD/.venv
#   bash scripts/setup-python.sh --with-sac # the same, plus SB3 SAC (torch: a few GB)
#   PYTHON=python3.11 VENV=/some/where bash scripts/setup-python.sh
set -euo pipefail
cd "$(dirname "$0")/.."

WITH_SAC=0
for arg in "$@"; do
    case "$arg" in
        --with-sac) WITH_SAC=1 ;;
        *) echo "setup-python: unknown argument $arg (usage: setup-python.sh [--with-sac])" >&2; exit 2 ;;
    esac
done

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
APT_PACKAGES="libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libosmesa6 libglfw3"

# 1. Headless GL libraries.
if command -v dpkg >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    missing=""
    for p in $APT_PACKAGES; do
        dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
    done
    if [ -n "$missing" ]; then
        SUDO=""
        [ "$(id -u)" = 0 ] || SUDO="sudo"
        echo "setup-python: installing apt packages:$missing"
        $SUDO apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
    fi
else
    echo "setup-python: no apt-get here; install EGL or OSMesa for MuJoCo yourself ($APT_PACKAGES)" >&2
fi

# 2. The venv (the interpreter must be built with --enable-shared: the bridge links libpython).
if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
shared=$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_config_var('Py_ENABLE_SHARED') or 0)")
if [ "$shared" != "1" ]; then
    echo "setup-python: $PYTHON has no shared libpython (Py_ENABLE_SHARED=0); the bridge cannot embed it" >&2
    exit 1
fi

# 3. Every package pinned: the direct pins of DESIGN.md and what they pulled in on this machine
#    kind (Debian 12, CPython 3.11), so that a fresh machine resolves exactly the same set.
REQ=$(mktemp)
CONSTRAINTS=$(mktemp)
trap 'rm -f "$REQ" "$CONSTRAINTS"' EXIT
cat >"$REQ" <<'PINS'
gymnasium==1.4.0
mujoco==3.3.0
metaworld==3.1.1
dm_control==1.0.28
gymnasium-robotics==1.4.2
Shimmy[dm-control]==2.0.1
numpy==2.2.6
scikit-image==0.25.2
PyOpenGL==3.1.9
imageio==2.37.0
absl-py==2.5.1
attrs==26.1.0
certifi==2026.10.19.post1
charset-normalizer==3.5.3
cloudpickle==3.1.3
dm-env==1.6
dm-tree==0.1.10
etils==1.15.0
Farama-Notifications==0.0.6
fsspec==2026.9.0
glfw==2.11.0
h5py==3.16.0
idna==3.22
Jinja2==3.1.6
labmaze==1.0.6
lazy-loader==0.6
lxml==6.2.1
MarkupSafe==3.0.4
networkx==3.6.1
packaging==26.4
pettingzoo==1.27.0
pillow==13.0.0
protobuf==7.37.0
pyparsing==3.3.3
requests==2.34.2
scipy==1.17.1
tifffile==2026.3.3
tqdm==4.70.1
typing_extensions==4.16.0
urllib3==2.8.0
wrapt==2.5.2
zipp==4.1.2
PINS

if "$VENV/bin/python" - "$REQ" <<'CHECK' 2>/dev/null; then
import sys, importlib.metadata as m, re
for line in open(sys.argv[1]):
    name, ver = line.strip().split("==")
    name = re.sub(r"\[.*\]", "", name)
    if m.version(name) != ver:
        sys.exit(1)
CHECK
    echo "setup-python: $VENV is up to date"
else
    echo "setup-python: installing pinned packages into $VENV (about a minute)"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-input -r "$REQ"
fi

# 3b. With --with-sac: stable-baselines3 and torch, the main pins as constraints (pip refuses
#     extras in a constraints file, hence the sed).
if [ "$WITH_SAC" = 1 ]; then
    SAC_REQ=scripts/requirements-sac.txt
    sb3=$(sed -n 's/^stable-baselines3==\([^ ;]*\).*/\1/p' "$SAC_REQ")
    torch=$(sed -n 's/^torch==\([^ ;]*\).*/\1/p' "$SAC_REQ")
    if "$VENV/bin/python" -c "
import sys, stable_baselines3, torch
sys.exit(0 if (stable_baselines3.__version__, torch.__version__.split('+')[0]) == ('$sb3', '$torch') else 1)
" >/dev/null 2>&1; then
        echo "setup-python: stable-baselines3 $sb3 (torch $torch) is installed"
    else
        echo "setup-python: installing $SAC_REQ into $VENV (torch is large: minutes)"
        sed 's/\[[^]]*\]//' "$REQ" >"$CONSTRAINTS"
        "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-input \
            -c "$CONSTRAINTS" -r "$SAC_REQ"
    fi
fi

# 4. Which GL backend works (the bridge picks EGL if it does, else OSMesa).
for gl in egl osmesa; do
    if MUJOCO_GL=$gl PYOPENGL_PLATFORM=$gl "$VENV/bin/python" -c "
import mujoco
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')
r = mujoco.Renderer(m, 16, 16); d = mujoco.MjData(m); mujoco.mj_forward(m, d); r.update_scene(d); r.render()
" >/dev/null 2>&1; then
        echo "setup-python: MUJOCO_GL=$gl works"
        echo "setup-python: done; export VIRTUAL_ENV=$PWD/$VENV PYO3_PYTHON=$PWD/$VENV/bin/python"
        exit 0
    fi
done
echo "setup-python: neither MUJOCO_GL=egl nor osmesa renders; pixel observations through the bridge will fail" >&2
exit 1
