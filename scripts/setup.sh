#!/usr/bin/env bash
# Installs what building and testing the rig needs on Debian 12, and nothing that is already there.
# Idempotent: every step first checks whether its work is done. Run as root (or with sudo available).
set -euo pipefail

say() { printf 'setup: %s\n' "$*"; }

as_root() {
  if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi
}

# Debian packages the build needs: OpenCV 4.6 with the contrib modules (aruco), libclang for the
# opencv binding generator, libudev for serialport, fontconfig and a font for the report plots,
# pkg-config, a C toolchain for the -sys crates (AprilTag's C source is compiled from the crate,
# see .cargo/config.toml), and Python's venv for the tests that drive peer tools (the xArm SDK,
# aniposelib, pyarrow), and ffmpeg, which encodes the LeRobot export's videos as LeRobot does.
packages=(
  build-essential pkg-config clang libclang-dev libudev-dev
  libfontconfig1-dev fonts-dejavu-core
  libopencv-dev libopencv-contrib-dev
  python3 python3-venv python3-pip
  ffmpeg
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$p")
  fi
done

# Node.js and npm, for the tests that read logs with Foxglove's own MCAP library and schemas
# (`npm install` / `npm pack` at test time): many machines have them from elsewhere (nvm, NodeSource).
if ! command -v npm >/dev/null 2>&1; then
  missing+=(npm)
fi

if ((${#missing[@]})); then
  say "installing Debian packages: ${missing[*]}"
  as_root apt-get update -qq
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  say "Debian packages already installed"
fi

# The Rust toolchain: the rig needs a current stable (Debian 12's rustc 1.63 is too old).
if [ -f "$HOME/.cargo/env" ]; then
  # shellcheck disable=SC1091
  . "$HOME/.cargo/env"
fi
if ! command -v cargo >/dev/null 2>&1; then
  say "error: no Rust toolchain found. Install the current stable Rust with rustup (profile minimal,"
  say "components rustfmt and clippy), open a new shell, and run this script again."
  exit 1
fi
say "$(cargo --version)"
