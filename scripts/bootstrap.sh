#!/usr/bin/env bash
# flexopt two-command setup.
#
#   bash scripts/bootstrap.sh setup          # set everything up, nothing else
#   bash scripts/bootstrap.sh test [ARGS..]  # set up, then run the test suite (ARGS go to pytest; without
#                                            # ARGS the numerical tests run once more under varied arithmetic)
#   bash scripts/bootstrap.sh paper [ARGS..] # set up, then run the main job (ARGS appended)
#
# Idempotent: every step is skipped quickly when already done (stamps / real checks).
# Steps: Debian packages -> .venv -> `ipopt` AMPL executable (built from Debian's
# coinor-ipopt source against the packaged libipopt) -> pip install -e '.[dev,ipopt,dask,lab,report,docs]'
# -> Pyomo PyNumero (ASL) extension -> the shipped studies' compiled kernels (not in test mode) -> requested job.
# Environment: FLEXOPT_SKIP_APT=1 skips the apt step; PYTHON=/path/python3 picks the
# interpreter used to create the venv; FLEXOPT_FORCE=1 redoes every step.
set -euo pipefail

# ---- main job of `bootstrap.sh paper` (single place to change it) --------------------
MAIN_JOB="flexopt run studies/paper.toml"
MAIN_JOB_FALLBACK="flexopt arm table1"   # used while `flexopt run` does not exist yet
# ---- test command of `bootstrap.sh test` ---------------------------------------------
TEST_CMD="python -m pytest -n 2 tests"
# ---- the second pass of `bootstrap.sh test`: the numerical tests under varied arithmetic ---------
NUMERICS_CMD="python -m pytest -n 2 -m numerics tests"

APT_PACKAGES=(coinor-libipopt-dev libamplsolver-dev liblapack-dev libblas-dev pkg-config
              build-essential dpkg-dev cmake chromium poppler-utils)

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
CACHE="$ROOT/.cache"
PY="$VENV/bin/python"
FORCE="${FLEXOPT_FORCE:-0}"
cd "$ROOT"

say()  { printf '\n\033[1m==> %s\033[0m\n' "$*"; }
info() { printf '    %s\n' "$*"; }
warn() { printf '    \033[33mWARNING:\033[0m %s\n' "$*" >&2; }
die()  { printf '\033[31mERROR:\033[0m %s\n' "$*" >&2; exit 1; }

MODE="${1:-setup}"
[[ $# -gt 0 ]] && shift
case "$MODE" in
  setup|test|paper) ;;
  -h|--help|help) sed -n '2,14p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
  *) die "unknown mode '$MODE' (use: setup | test | paper)" ;;
esac

SUDO=()
if [[ $(id -u) -ne 0 ]]; then
  if command -v sudo >/dev/null 2>&1; then SUDO=(sudo); else SUDO=(); fi
fi
export DEBIAN_FRONTEND=noninteractive

T_START=$SECONDS

# ---------------------------------------------------------------------------- 1. apt
pkg_installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
python_h_present() {
  "$1" -c 'import os, sys, sysconfig; sys.exit(not os.path.isfile(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' 2>/dev/null
}

step_apt() {
  say "Debian packages"
  if [[ "${FLEXOPT_SKIP_APT:-0}" == 1 ]]; then info "skipped (FLEXOPT_SKIP_APT=1)"; return; fi
  command -v dpkg-query >/dev/null 2>&1 || die "not a Debian/Ubuntu system (no dpkg-query); install the equivalents of: ${APT_PACKAGES[*]}"
  local missing=() p
  for p in "${APT_PACKAGES[@]}"; do pkg_installed "$p" || missing+=("$p"); done
  # python3-venv only matters when the python3 we use cannot create venvs (Debian's python).
  local base_py="${PYTHON:-python3}"
  if [[ ! -x "$PY" ]] && ! "$base_py" -c 'import venv, ensurepip' >/dev/null 2>&1; then
    pkg_installed python3-venv || missing+=(python3-venv)
  fi
  # cyipopt (and PyNumero's build) compile against Python.h: a Debian python3 ships it
  # only in pythonX.Y-dev. Checked on the interpreter the venv is (or will be) made from.
  local hdr_py="$base_py"; [[ -x "$PY" ]] && hdr_py="$PY"
  if ! python_h_present "$hdr_py"; then
    local pyexe pyver
    pyexe="$("$hdr_py" -c 'import sys; print(getattr(sys, "_base_executable", sys.executable))' 2>/dev/null || true)"
    pyver="$("$hdr_py" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || true)"
    if [[ -n "$pyver" && -n "$pyexe" ]] && dpkg -S "$(readlink -f "$pyexe")" >/dev/null 2>&1; then
      pkg_installed "python$pyver-dev" || missing+=("python$pyver-dev")
    else
      warn "no Python.h for $hdr_py (not a Debian python); cyipopt will not build"
    fi
  fi
  if [[ ${#missing[@]} -eq 0 ]]; then info "all present"; return; fi
  info "installing: ${missing[*]}"
  "${SUDO[@]}" apt-get update -qq
  "${SUDO[@]}" apt-get install -y -qq "${missing[@]}"
}

# ---------------------------------------------------------------------------- 2. venv
step_venv() {
  say "Python venv ($VENV)"
  if [[ -x "$PY" ]] && "$PY" -c 'import sys; assert sys.version_info >= (3, 11)' 2>/dev/null; then
    info "present: $("$PY" --version)"; return
  fi
  local base_py="${PYTHON:-python3}"
  "$base_py" -c 'import sys; assert sys.version_info >= (3, 11), sys.version' \
    || die "$base_py is older than 3.11; set PYTHON=/path/to/python3.11+"
  "$base_py" -m venv "$VENV"
  "$PY" -m pip install -q --upgrade pip || warn "could not upgrade pip; continuing"
  info "created with $("$PY" --version)"
}

# ----------------------------------------------------- 3. ipopt AMPL executable (.venv/bin/ipopt)
# Debian 12 ships libipopt (3.11.9) but no `ipopt` executable. We fetch Debian's own
# coinor-ipopt source with a PRIVATE apt configuration under .cache/apt-src (deb-src
# entries derived at run time from this machine's apt sources; the system apt config
# is not touched) and compile the two AMPL driver files against the packaged libraries.
APTSRC="$CACHE/apt-src"
APT_ETC="${FLEXOPT_APT_ETC:-/etc/apt}"   # where the machine's apt sources are read from
APT_OPTS=(-o "Dir::Etc::SourceList=/dev/null" -o "Dir::Etc::SourceParts=$APTSRC/parts"
          -o "Dir::State::Lists=$APTSRC/lists" -o "APT::Sandbox::User=root")

derive_src_lists() {
  rm -rf "$APTSRC/parts"; mkdir -p "$APTSRC/parts" "$APTSRC/lists/partial"
  local f n=0
  shopt -s nullglob
  for f in "$APT_ETC"/sources.list.d/*.sources; do          # deb822 stanzas
    awk 'BEGIN{IGNORECASE=1}
         /^[[:space:]]*Types:/ { print "Types: deb-src"; next } { print }' "$f" \
      > "$APTSRC/parts/$(basename "$f")"
    n=$((n + 1))
  done
  for f in "$APT_ETC"/sources.list "$APT_ETC"/sources.list.d/*.list; do   # classic one-liners
    [[ -f "$f" ]] || continue
    if grep -Eq '^[[:space:]]*deb[[:space:]]' "$f"; then
      sed -nE 's/^[[:space:]]*deb[[:space:]]/deb-src /p' "$f" > "$APTSRC/parts/$(basename "$f" .list)-src.list"
      n=$((n + 1))
    fi
  done
  shopt -u nullglob
  [[ $n -gt 0 ]] || die "no apt sources found under $APT_ETC to derive deb-src entries from"
}

ipopt_stamp_value() {
  # identity of what the executable was built against
  printf '%s|%s' "$(dpkg-query -W -f='${Version}' coinor-libipopt-dev 2>/dev/null || echo none)" \
                 "$(dpkg-query -W -f='${Version}' libamplsolver-dev 2>/dev/null || echo none)"
}

step_ipopt_exe() {
  say "ipopt AMPL executable ($VENV/bin/ipopt)"
  local stamp="$VENV/.flexopt-ipopt-stamp" want
  want="$(ipopt_stamp_value)"
  if [[ "$FORCE" != 1 && -x "$VENV/bin/ipopt" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]] \
     && "$VENV/bin/ipopt" -v >/dev/null 2>&1; then
    info "present: $("$VENV/bin/ipopt" -v 2>&1 | head -n1)"; return
  fi
  pkg_installed coinor-libipopt-dev || die "coinor-libipopt-dev is not installed (apt step skipped?)"
  local srcver src
  srcver="$(dpkg-query -W -f='${source:Version}' coinor-libipopt-dev)"
  src="$(find "$APTSRC" -maxdepth 1 -type d -name 'coinor-ipopt-*' 2>/dev/null | head -n1 || true)"
  if [[ -z "$src" || ! -f "$APTSRC/.src-$srcver" ]]; then
    info "fetching Debian source coinor-ipopt=$srcver (private apt config in ${APTSRC#"$ROOT"/})"
    derive_src_lists
    apt-get "${APT_OPTS[@]}" -qq update || warn "apt-get update (deb-src) reported errors; trying anyway"
    find "$APTSRC" -maxdepth 1 -mindepth 1 ! -name parts ! -name lists -exec rm -rf {} +
    ( cd "$APTSRC" && { apt-get "${APT_OPTS[@]}" -qq source "coinor-ipopt=$srcver" \
                          || apt-get "${APT_OPTS[@]}" -qq source coinor-ipopt; } ) >/dev/null
    touch "$APTSRC/.src-$srcver"
    src="$(find "$APTSRC" -maxdepth 1 -type d -name 'coinor-ipopt-*' | head -n1)"
    [[ -n "$src" ]] || die "apt-get source coinor-ipopt produced no source tree"
  fi
  local amp tmat
  amp="$(find "$src" -type f -name ampl_ipopt.cpp -path '*Apps/AmplSolver/*' | head -n1)"
  [[ -n "$amp" ]] || die "Apps/AmplSolver/ampl_ipopt.cpp not found in $src"
  amp="$(dirname "$amp")"
  tmat="$(find "$src" -type d -path '*src/LinAlg/TMatrices' | head -n1)"
  [[ -n "$tmat" ]] || die "src/LinAlg/TMatrices not found in $src"
  local out="$CACHE/ipopt-build"; mkdir -p "$out"
  info "compiling ${amp#"$ROOT"/}/{AmplTNLP,ampl_ipopt}.cpp"
  # HAVE_* are the configure results the Debian library was built with (config_ipopt.h
  # is not installed); the link uses pkg-config's libipopt flags plus the netlib ASL.
  g++ -O2 -DHAVE_CSTRING -DHAVE_CSTDIO -DHAVE_CSTDDEF -DHAVE_CMATH -DHAVE_CASSERT \
      -I"$amp" -I"$tmat" -I/usr/include/coin -I/usr/include/ampl-netlib-solvers \
      $(pkg-config --cflags ipopt 2>/dev/null || true) \
      "$amp/AmplTNLP.cpp" "$amp/ampl_ipopt.cpp" -o "$out/ipopt" \
      $(pkg-config --libs ipopt 2>/dev/null || echo -lipopt) -lamplsolver -ldl -lm
  install -m 0755 "$out/ipopt" "$VENV/bin/ipopt"
  "$VENV/bin/ipopt" -v >/dev/null 2>&1 || die "built ipopt does not run: $("$VENV/bin/ipopt" -v 2>&1 || true)"
  printf '%s' "$want" > "$stamp"
  info "installed: $("$VENV/bin/ipopt" -v 2>&1 | head -n1)"
}

# ---------------------------------------------------------------------------- 4. pip
step_pip() {
  say "pip install -e '.[dev,ipopt,dask,lab,report,docs]'"
  local stamp="$VENV/.flexopt-pip-stamp" want nocy have=""
  want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
  # a fallback install (no cyipopt) is redone once its build prerequisites change
  nocy="$want|without-cyipopt|pyh=$(python_h_present "$PY" && echo 1 || echo 0)|$(ipopt_stamp_value)"
  [[ -f "$stamp" ]] && have="$(cat "$stamp")"
  if [[ "$FORCE" != 1 && "$have" == "$want" ]] \
     && "$PY" -c 'import importlib.util as u, sys; sys.exit(u.find_spec("cyipopt") is None)' 2>/dev/null; then
    info "up to date (pyproject.toml unchanged)"; return
  fi
  if [[ "$FORCE" != 1 && "$have" == "$nocy" ]]; then
    info "up to date without cyipopt (its prerequisites unchanged; see ${CACHE#"$ROOT"/}/pip-install.log)"; return
  fi
  local log="$CACHE/pip-install.log"; mkdir -p "$CACHE"
  if "$PY" -m pip install -q -e '.[dev,ipopt,dask,lab,report,docs]' >"$log" 2>&1; then
    info "installed with cyipopt"
  else
    warn "pip install -e '.[dev,ipopt,dask,lab,report,docs]' failed (most likely cyipopt did not build; see ${log#"$ROOT"/})."
    warn "continuing without cyipopt: the ipopt executable is the primary solver."
    "$PY" -m pip install -q -e '.[dev,dask,lab,report,docs]' || die "pip install -e '.[dev,dask,lab,report,docs]' failed"
    want="$nocy"
  fi
  printf '%s' "$want" > "$stamp"
}

# ---------------------------------------------------------------------------- 5. PyNumero
step_pynumero() {
  say "Pyomo PyNumero ASL extension"
  local check='from pyomo.contrib.pynumero.asl import AmplInterface as A; import sys; sys.exit(0 if A.available() else 1)'
  if [[ "$FORCE" != 1 ]] && "$PY" -c "$check" 2>/dev/null; then info "available"; return; fi
  local asl_lib
  asl_lib="$(dpkg -L libamplsolver-dev 2>/dev/null | grep -E '/libamplsolver\.so$' | head -n1 || true)"
  [[ -n "$asl_lib" ]] || asl_lib="$(ldconfig -p | awk '/libamplsolver\.so /{print $NF; exit}')"
  [[ -n "$asl_lib" ]] || { warn "libamplsolver.so not found; skipping PyNumero"; return; }
  local log="$CACHE/pynumero-build.log" bdir="$CACHE/pynumero-build"
  mkdir -p "$bdir"
  if ( cd "$bdir" && "$PY" -m pyomo.contrib.pynumero.build \
         -DASL_INCLUDE_DIR=/usr/include/ampl-netlib-solvers -DASL_LIBRARY="$asl_lib" ) >"$log" 2>&1 \
     && "$PY" -c "$check"; then
    info "built ($(grep -o 'Installed PyNumero libraries to .*' "$log" || echo ok))"
  else
    warn "PyNumero build failed (see ${log#"$ROOT"/}); Pyomo's 'cyipopt' interface will be unavailable"
  fi
}

# ---------------------------------------------------------------------------- 6. compiled kernels
# The numba kernels of the shipped studies' arm structures, compiled into the per-user cache
# ($FLEXOPT_CACHE, default ~/.cache/flexopt) that the main job reads, so that it compiles nothing; with a
# warm cache this only loads them (a few seconds). Not in `test` mode: the suite warms what it uses.
step_kernels() {
  say "compiled kernels of the shipped studies (scripts/compile_kernels.py)"
  if [[ "$MODE" == test ]]; then info "skipped in test mode"; return; fi
  "$PY" scripts/compile_kernels.py || warn "kernel compilation failed (see above); the main job compiles what it needs"
}

step_apt
step_venv
step_ipopt_exe
step_pip
step_pynumero
step_kernels
say "setup done in $((SECONDS - T_START)) s"

export PATH="$VENV/bin:$PATH"
case "$MODE" in
  setup) ;;
  test)
    # lint before the tests: ruff (config in pyproject.toml), then mypy on model, control, simulation
    lint() {
      say "lint: ruff check, mypy"
      "$VENV/bin/ruff" check flexopt tests bench scripts || die "ruff check found problems (see above)"
      "$VENV/bin/mypy" || die "mypy found problems in flexopt/model, flexopt/control or flexopt/simulation"
    }
    lint
    say "tests: $TEST_CMD $*"
    # shellcheck disable=SC2086
    if [[ $# -gt 0 ]]; then exec "$VENV/bin/"$TEST_CMD "$@"; fi
    # shellcheck disable=SC2086
    "$VENV/bin/"$TEST_CMD || exit $?
    # The numerical tests once more under other arithmetic, so that a bound tighter than the method
    # promises fails here too and not only on another CPU: numba without the host's vector extensions,
    # OpenBLAS on another kernel (left alone when the machine sets OPENBLAS_CORETYPE itself: some CPUs
    # need it), numpy without its AVX-512 paths where the CPU has them.
    varied=(NUMBA_CPU_NAME=generic)
    if [[ -z "${OPENBLAS_CORETYPE:-}" ]]; then varied+=(OPENBLAS_CORETYPE=Haswell); fi
    avx512="$("$PY" -c 'from numpy._core import _multiarray_umath as m; print(" ".join(t for t in m.__cpu_dispatch__ if t.startswith(("X86_V4", "AVX512")) and m.__cpu_features__.get(t)))' 2>/dev/null || true)"
    if [[ -n "$avx512" ]]; then varied+=("NPY_DISABLE_CPU_FEATURES=$avx512"); fi
    say "numerical tests under varied arithmetic: ${varied[*]} $NUMERICS_CMD"
    # shellcheck disable=SC2086
    exec env "${varied[@]}" "$VENV/bin/"$NUMERICS_CMD
    ;;
  paper)
    job="$MAIN_JOB"
    if [[ "$job" == "flexopt run"* ]] && ! "$VENV/bin/flexopt" run --help >/dev/null 2>&1; then
      job="$MAIN_JOB_FALLBACK"
      warn "'$MAIN_JOB' is not available yet; running '$job' instead"
    fi
    say "main job: $job $*"
    # shellcheck disable=SC2086
    exec "$VENV/bin/"$job "$@"
    ;;
esac
