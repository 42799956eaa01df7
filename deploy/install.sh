#!/usr/bin/env bash
# Installs falcon-companion as a systemd service: the binary, the unit, the config (only
# if none is there: an operator's edits are never overwritten), the README, and the
# service user (a systemd-sysusers entry: user falcon, in group dialout). Idempotent.
#
#   deploy/install.sh [--uninstall]
#
# DESTDIR=/path stages the tree under a scratch root instead of / (nothing is started);
# BIN=path picks the binary (default target/release/falcon-companion).
# --uninstall removes what it installed, the config included; the recorded data in
# /var/lib/falcon-companion is left alone.
set -euo pipefail
cd "$(dirname "$0")/.."

DESTDIR="${DESTDIR:-}"
BIN="${BIN:-target/release/falcon-companion}"
PREFIX=/usr/local

bin="$DESTDIR$PREFIX/bin/falcon-companion"
unit="$DESTDIR/etc/systemd/system/falcon-companion.service"
config_dir="$DESTDIR/etc/falcon-companion"
sysusers="$DESTDIR/usr/lib/sysusers.d/falcon-companion.conf"
doc="$DESTDIR$PREFIX/share/doc/falcon-companion/README.md"
live() { [[ -z "$DESTDIR" ]]; }

if [[ "${1:-}" == "--uninstall" ]]; then
  if live && command -v systemctl >/dev/null; then
    systemctl disable --now falcon-companion.service 2>/dev/null || true
  fi
  rm -f "$bin" "$unit" "$sysusers" "$doc" "$config_dir/config.toml"
  rmdir "$config_dir" "$(dirname "$doc")" 2>/dev/null || true
  if live && command -v systemctl >/dev/null; then systemctl daemon-reload; fi
  echo "falcon-companion uninstalled${DESTDIR:+ from $DESTDIR} (recorded data in /var/lib/falcon-companion kept)"
  exit 0
elif [[ -n "${1:-}" ]]; then
  echo "usage: deploy/install.sh [--uninstall]" >&2
  exit 2
fi

if [[ ! -x "$BIN" ]]; then
  echo "no binary at $BIN: build it with 'cargo build --release' or pass BIN=path" >&2
  exit 1
fi
install -D -m 0755 "$BIN" "$bin"
install -D -m 0644 deploy/falcon-companion.service "$unit"
install -D -m 0644 README.md "$doc"
if [[ ! -e "$config_dir/config.toml" ]]; then
  install -D -m 0644 deploy/config.toml "$config_dir/config.toml"
fi
mkdir -p "$(dirname "$sysusers")"
printf 'u falcon - "falcon-companion" /var/lib/falcon-companion\nm falcon dialout\n' > "$sysusers.tmp"
chmod 0644 "$sysusers.tmp"
mv "$sysusers.tmp" "$sysusers"

if live; then
  if command -v systemd-sysusers >/dev/null; then
    systemd-sysusers "$sysusers"
  elif ! id falcon >/dev/null 2>&1; then
    useradd --system --home-dir /var/lib/falcon-companion --shell /usr/sbin/nologin --groups dialout falcon
  fi
  if command -v systemctl >/dev/null; then systemctl daemon-reload; fi
  echo "installed; edit /etc/falcon-companion/config.toml, then: systemctl enable --now falcon-companion"
else
  echo "staged under $DESTDIR"
fi
