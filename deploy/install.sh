#!/usr/bin/env bash
# Installs rtarm as systemd services: the binaries, the configs, the units, the rtarm user.
# Idempotent: a second run changes nothing; a config under /etc/rtarm that differs from the
# shipped one (you edited it) is kept, and the shipped version is put beside it as *.new.
# Nothing is enabled or started unless --enable is given.
#
#   deploy/install.sh [--prefix DIR] [--destdir DIR] [--from DIR] [--dry-run] [--enable]
#
#   --prefix DIR   where the binaries go: DIR/bin (default /usr/local; the installed units'
#                  ExecStart= follow it)
#   --destdir DIR  stage everything under DIR instead of / (packaging, tests); the live system
#                  is not touched: no systemd-sysusers, no systemctl
#   --from DIR     take the built binaries from DIR (default: target/release of the repository)
#   --dry-run      print what would be done, do nothing
#   --enable       also: systemctl enable --now rtarm-plant-sim.service rtarm-daemon.service
#                  (with a hardware driver, enable rtarm-daemon.service and the driver's unit
#                  yourself instead)
#
# Build first, from the repository: cargo build --release --locked
set -euo pipefail

usage() { sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//'; }

prefix=/usr/local
destdir=
bin_src=
dry_run=0
enable=0
while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) [ $# -ge 2 ] || { echo "install.sh: --prefix needs a directory" >&2; exit 2; }; prefix=$2; shift 2 ;;
        --prefix=*) prefix=${1#--prefix=}; shift ;;
        --destdir) [ $# -ge 2 ] || { echo "install.sh: --destdir needs a directory" >&2; exit 2; }; destdir=$2; shift 2 ;;
        --destdir=*) destdir=${1#--destdir=}; shift ;;
        --from) [ $# -ge 2 ] || { echo "install.sh: --from needs a directory" >&2; exit 2; }; bin_src=$2; shift 2 ;;
        --from=*) bin_src=${1#--from=}; shift ;;
        --dry-run) dry_run=1; shift ;;
        --enable) enable=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown option $1" >&2; usage >&2; exit 2 ;;
    esac
done
case "$prefix" in
    /*) ;;
    *) echo "install.sh: --prefix must be an absolute path, not $prefix" >&2; exit 2 ;;
esac
prefix=${prefix%/}
destdir=${destdir%/}
if [ -n "$destdir" ] && [ "$enable" = 1 ]; then
    echo "install.sh: --enable acts on the live system; it cannot be combined with --destdir" >&2
    exit 2
fi

here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/.." && pwd)
bin_src=${bin_src:-$repo/target/release}
for b in rtarm-daemon rtarm-plant-sim rtarm rtarm-bridge; do
    if [ ! -x "$bin_src/$b" ]; then
        echo "install.sh: $bin_src/$b is missing: build first (cargo build --release --locked)" >&2
        exit 1
    fi
done

bin_dir=$destdir$prefix/bin
etc_dir=$destdir/etc/rtarm
unit_dir=$destdir/etc/systemd/system
sysusers_dir=$destdir/etc/sysusers.d

# Runs (or, with --dry-run, prints) one command.
run() {
    echo "+ $*"
    if [ "$dry_run" = 0 ]; then
        "$@"
    fi
}

# install_file SRC DST MODE: installs SRC as DST if DST is missing or different.
install_file() {
    if [ -f "$2" ] && cmp -s "$1" "$2"; then
        echo "  unchanged $2"
        return
    fi
    run install -D -m "$3" "$1" "$2"
}

# install_config SRC DST: a config; one that exists and differs is kept, SRC goes to DST.new.
install_config() {
    if [ ! -e "$2" ]; then
        install_file "$1" "$2" 0644
    elif cmp -s "$1" "$2"; then
        echo "  unchanged $2"
    else
        echo "  kept $2 (it differs from the shipped one, which is installed as $2.new)"
        install_file "$1" "$2.new" 0644
    fi
}

# install_iceoryx2_config SRC DST: the iceoryx2 config with a per-install random file prefix
# (rtarm_<16 hex digits>_ instead of the shipped rtarm_), mode 0640: another local user cannot
# predict the names of the domain's files in /dev/shm and so cannot pre-create one to block the
# units (rtarm's StrictModes check would refuse such a file by name; with an unpredictable prefix
# there is none). An installed file that differs from the shipped one only in its prefix counts
# as unchanged; one edited otherwise is kept (the shipped one, with a fresh prefix, goes to .new).
install_iceoryx2_config() {
    local tmp
    tmp=$(mktemp)
    local random
    random=$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')
    sed "s/^prefix = \"rtarm_\"\$/prefix = \"rtarm_${random}_\"/" "$1" >"$tmp"
    if [ ! -e "$2" ]; then
        install_file "$tmp" "$2" 0640
    elif cmp -s <(sed 's/^prefix = .*/prefix/' "$1") <(sed 's/^prefix = .*/prefix/' "$2"); then
        echo "  unchanged $2"
    else
        echo "  kept $2 (it differs from the shipped one, which is installed as $2.new)"
        install_file "$tmp" "$2.new" 0640
    fi
    rm -f "$tmp"
}

# A unit, with ExecStart= following --prefix.
install_unit() {
    local src=$1 dst=$unit_dir/$(basename "$1")
    if [ "$prefix" = /usr/local ]; then
        install_file "$src" "$dst" 0644
        return
    fi
    local tmp
    tmp=$(mktemp)
    sed "s#^ExecStart=/usr/local/bin/#ExecStart=$prefix/bin/#" "$src" >"$tmp"
    install_file "$tmp" "$dst" 0644
    rm -f "$tmp"
}

echo "binaries -> $bin_dir"
for b in rtarm-daemon rtarm-plant-sim rtarm rtarm-bridge; do
    install_file "$bin_src/$b" "$bin_dir/$b" 0755
done

echo "configs -> $etc_dir"
install_config "$here/config/daemon.toml" "$etc_dir/daemon.toml"
install_config "$here/config/plant-sim.toml" "$etc_dir/plant-sim.toml"
install_iceoryx2_config "$here/iceoryx2/iceoryx2.toml" "$etc_dir/iceoryx2.toml"

echo "units -> $unit_dir"
for u in rtarm-daemon.service rtarm-plant-sim.service rtarm-record.service rtarm-bridge.service rtarm.target; do
    install_unit "$here/systemd/$u"
done

echo "user -> $sysusers_dir/rtarm.conf"
install_file "$here/sysusers.d/rtarm.conf" "$sysusers_dir/rtarm.conf" 0644

if [ -n "$destdir" ]; then
    echo "staged under $destdir: the live system was not touched (no sysusers, no systemctl)"
    exit 0
fi

if getent passwd rtarm >/dev/null; then
    echo "  user rtarm exists"
elif command -v systemd-sysusers >/dev/null; then
    run systemd-sysusers "$sysusers_dir/rtarm.conf"
else
    run useradd --system --user-group --no-create-home --home-dir / --shell /usr/sbin/nologin \
        --comment "rtarm real-time arm control" rtarm
fi

# The services read the iceoryx2 config (0640): its group is theirs.
if [ -f "$etc_dir/iceoryx2.toml" ] && getent group rtarm >/dev/null; then
    run chgrp rtarm "$etc_dir/iceoryx2.toml"
fi

if [ -d /run/systemd/system ]; then
    run systemctl daemon-reload
    if [ "$enable" = 1 ]; then
        run systemctl enable --now rtarm-plant-sim.service rtarm-daemon.service
    else
        echo "nothing enabled or started; to run: systemctl enable --now rtarm-plant-sim rtarm-daemon"
    fi
elif [ "$enable" = 1 ]; then
    echo "install.sh: systemd is not running here: cannot daemon-reload or enable" >&2
    exit 1
else
    echo "systemd is not running here: skipped systemctl daemon-reload"
fi
