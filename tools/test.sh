#!/usr/bin/env bash
# The one set-up and test run of r4: README's test command and CI (.ci/run) both run this
# file, so the two cannot drift. On a fresh Debian machine with nothing but the toolchains
# (Rust, Python, Node), as root, it installs everything the tests use, builds, and runs every
# test binary; where it cannot install what is missing, it stops at once with the list and the
# one command that installs it, instead of failing one test binary at a time later.
#
#   bash tools/test.sh                 # set up, build, run every test (--no-fail-fast)
#   bash tools/test.sh --lint          # the same with CI's lint gates (rustfmt, clippy) first
#   bash tools/test.sh --setup-only    # only the set-up (packages, cargo-deb, pip, npm)
#   bash tools/test.sh -- --test swap  # anything after -- goes to `cargo test`
#
# Each phase prints its wall time, and a summary of them closes the run.
set -euo pipefail
cd "$(dirname "$0")/.."

export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
export RUST_BACKTRACE="${RUST_BACKTRACE:-1}"

lint=0
setup_only=0
test_args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --lint) lint=1 ;;
    --setup-only) setup_only=1 ;;
    --) shift; test_args=("$@"); break ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "tools/test.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
  shift
done

phases=()
phase_name=""
phase_t0=0
phase() {
  local now
  now=$(date +%s)
  if [ -n "$phase_name" ]; then
    phases+=("$(printf '%-28s %5d s' "$phase_name" $((now - phase_t0)))")
    echo "== $phase_name: $((now - phase_t0)) s"
  fi
  phase_name="$1"
  phase_t0=$now
  [ -n "$phase_name" ] && echo "== $phase_name"
  return 0
}
summary() {
  phase ""
  echo "== wall time by phase"
  printf '   %s\n' "${phases[@]}"
}
trap 'status=$?; [ -n "$phase_name" ] && echo "== $phase_name failed (exit $status)"; exit $status' ERR

# ---------------------------------------------------------------------------------------------
# Debian packages. One line per tool the tests run: the command, its Debian package, and what
# needs it. A fresh machine of this kind lacks tshark, lintian, debootstrap, systemd-container
# and rt-tests; the others are checked so that a leaner machine says so too.
TOOLS=(
  "tshark          tshark            Wireshark's dissector judges the EtherCAT frames (ethercat, ethercrab tests)"
  "ip              iproute2          network namespaces and veth pairs (ethercat, remote tests)"
  "lintian         lintian           checks the Debian package (systemd tests)"
  "dpkg-deb        dpkg              builds the Debian package (systemd tests)"
  "dpkg-shlibdeps  dpkg-dev          the package's Depends (cargo-deb, systemd tests)"
  "debootstrap     debootstrap       the container's root file system (systemd tests)"
  "systemd-nspawn  systemd-container boots systemd in a container (systemd tests)"
  "systemd-analyze systemd           verifies the unit files (systemd tests)"
  "nsenter         util-linux        runs systemctl inside the container (systemd tests)"
  "setpriv         util-linux        runs a client as another user (systemd tests)"
  "useradd         passwd            a second user that must be refused (systemd tests)"
  "mount           mount             a full tmpfs for the logger (hostile tests)"
  "cyclictest      rt-tests          wake-up latency beside the driver (r4 bench, bench test)"
  "openssl         openssl           the remote tests' mutual-TLS certificates"
  "pgrep           procps            finds a stack's controller to stop it (replay tests)"
  "node            nodejs            Foxglove's own protocol client (foxglove tests)"
  "npm             npm               installs Foxglove's npm packages (foxglove tests)"
)

missing_packages() {
  local line cmd pkg
  for line in "${TOOLS[@]}"; do
    read -r cmd pkg _ <<<"$line"
    if ! command -v "$cmd" >/dev/null && [ ! -x "/usr/sbin/$cmd" ] && [ ! -x "/sbin/$cmd" ]; then
      echo "$pkg"
    fi
  done
  # The MCAP cross-check and the Python client make virtual environments.
  python3 -c 'import venv, ensurepip' 2>/dev/null || echo python3-venv
}

explain_missing() {
  local line cmd pkg why
  for line in "${TOOLS[@]}"; do
    read -r cmd pkg why <<<"$line"
    if ! command -v "$cmd" >/dev/null && [ ! -x "/usr/sbin/$cmd" ] && [ ! -x "/sbin/$cmd" ]; then
      printf '  %-16s (Debian package %s): %s\n' "$cmd" "$pkg" "$why"
    fi
  done
  python3 -c 'import venv, ensurepip' 2>/dev/null ||
    printf '  %-16s (Debian package %s): %s\n' "python3 venv" python3-venv "the tests' Python environments"
}

phase "Debian packages"
if ! command -v python3 >/dev/null; then
  echo "python3 is missing: the tests need Python 3.9 or newer with venv and pip" >&2
  exit 1
fi
mapfile -t need < <(missing_packages | sort -u)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing ${need[*]}"
    # tshark's package asks whether non-root users may capture: preseed "no".
    echo "wireshark-common wireshark-common/install-setuid boolean false" |
      debconf-set-selections 2>/dev/null || true
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
    mapfile -t still < <(missing_packages | sort -u)
    if [ ${#still[@]} -gt 0 ]; then
      echo "apt-get installed the packages, yet these are still missing: ${still[*]}" >&2
      exit 1
    fi
  else
    echo "The tests need tools this machine lacks:" >&2
    explain_missing >&2
    echo "Install them with:" >&2
    echo "  sudo apt-get update && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y ${need[*]}" >&2
    exit 1
  fi
else
  echo "all present"
fi

# The tests that make network namespaces, raw sockets, a container, a second user and a tmpfs
# need root; without it they would fail one by one, so say it once, now.
if [ "$(id -u)" != 0 ]; then
  echo "The tests need root (network namespaces and veth pairs, raw sockets, systemd-nspawn," >&2
  echo "useradd, mount): run it as root (sudo bash tools/test.sh)" >&2
  exit 1
fi

# cargo-deb builds the Debian package (README "Running as systemd services") that the systemd
# tests check with lintian and install in a booted container: a pinned release, built once.
phase "cargo-deb"
CARGO_DEB_VERSION=3.8.0
cargo_deb="$(command -v cargo-deb || echo "${CARGO_HOME:-$HOME/.cargo}/bin/cargo-deb")"
if ! "$cargo_deb" --version 2>/dev/null | grep -qx "cargo-deb $CARGO_DEB_VERSION"; then
  cargo install cargo-deb --version "$CARGO_DEB_VERSION" --locked --quiet
else
  echo "cargo-deb $CARGO_DEB_VERSION present"
fi

if [ "$lint" = 1 ]; then
  # Lint gates: rustfmt's layout (rustfmt.toml) and clippy without a warning, every target.
  phase "rustfmt"
  cargo fmt --all --check
  phase "clippy"
  cargo clippy --release --workspace --all-targets -- -D warnings
fi

phase "build"
cargo build --release --workspace

# The pip and npm packages the tests use (Python MCAP readers, r4_client with iceoryx2 and
# numpy, Foxglove's protocol client and parsers), installed once under target/ by the same
# code the tests call, so a registry that cannot be reached fails here, not in a test.
phase "pip and npm packages"
./target/release/r4-test-setup

if [ "$setup_only" = 1 ]; then
  summary
  exit 0
fi

phase "tests"
set +e
cargo test --release --workspace --no-fail-fast "${test_args[@]}"
status=$?
set -e
summary
exit $status
