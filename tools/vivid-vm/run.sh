#!/usr/bin/env bash
# A real V4L2 test without a camera: boot Debian's own kernel under QEMU
# (software emulation, no KVM needed) with a busybox initramfs that loads the
# `vivid` test driver and runs `quadmark stream` on its capture device
# (GREY, YUYV and NV12 with padded strides, the automatic format choice, and
# the bad-input cases: missing device, a node that cannot capture, a busy
# device, a disconnect mid-stream), then check what came back.
#
#   tools/vivid-vm/run.sh            # builds quadmark --features v4l2 (release)
#   QUADMARK_BIN=path/to/quadmark tools/vivid-vm/run.sh
#
# Needs root for apt-get when qemu-system-x86, busybox-static, cpio or kmod
# are missing. Downloads (the kernel package) and the unpacked kernel are
# cached under target/vivid-vm/ (VIVID_VM_CACHE overrides), so reruns only
# rebuild the initramfs and boot. Results: target/vivid-vm/out/ (the VM's
# files, console.log). Exit status 0 when every check passes, 1 otherwise,
# with the failed checks named.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
cache="${VIVID_VM_CACHE:-$repo/target/vivid-vm}"
frames="${VIVID_VM_FRAMES:-40}"
boot_timeout="${VIVID_VM_TIMEOUT:-170}"
t_start=$(date +%s)

die() {
    echo "vivid-vm: FAILED: $*" >&2
    exit 1
}
note() { echo "vivid-vm: $*" >&2; }

# --- host tools ---------------------------------------------------------
missing=()
command -v qemu-system-x86_64 >/dev/null || missing+=(qemu-system-x86)
{ [ -x /bin/busybox ] && /bin/busybox --list 2>/dev/null | grep -x insmod >/dev/null; } || missing+=(busybox-static)
command -v cpio >/dev/null || missing+=(cpio)
{ command -v depmod >/dev/null && command -v modprobe >/dev/null; } || missing+=(kmod)
command -v python3 >/dev/null || missing+=(python3)
if [ ${#missing[@]} -gt 0 ]; then
    note "installing ${missing[*]}"
    apt-get update -qq || die "apt-get update failed"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null ||
        die "apt-get install ${missing[*]} failed"
fi
file /bin/busybox 2>/dev/null | grep -q "statically linked" ||
    ldd /bin/busybox 2>&1 | grep -q "not a dynamic" ||
    die "/bin/busybox is not statically linked (install busybox-static)"

# --- the quadmark binary ------------------------------------------------
bin="${QUADMARK_BIN:-}"
grab="${QUADMARK_GRAB_BIN:-}"
if [ -z "$bin" ] || [ -z "$grab" ]; then
    note "building quadmark and the v4l2_grab example (release, --features v4l2)"
    (cd "$repo" && cargo build --release -p quadmark-host --features v4l2 --bin quadmark --example v4l2_grab --locked) ||
        die "cargo build --features v4l2 failed"
    bin="${bin:-${CARGO_TARGET_DIR:-$repo/target}/release/quadmark}"
    grab="${grab:-${CARGO_TARGET_DIR:-$repo/target}/release/examples/v4l2_grab}"
fi
[ -x "$bin" ] || die "no quadmark binary at $bin"
[ -x "$grab" ] || die "no v4l2_grab binary at $grab"

# --- Debian's kernel ----------------------------------------------------
mkdir -p "$cache/debs"
pkg_of() { apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ {print $2; exit}'; }
pkg="$(pkg_of)"
if [ -z "$pkg" ]; then
    apt-get update -qq || die "apt-get update failed"
    pkg="$(pkg_of)"
fi
[ -n "$pkg" ] || die "apt-cache knows no linux-image-amd64 (no Debian archive?)"
deb="$(ls "$cache/debs/${pkg}"_*.deb 2>/dev/null | head -n 1 || true)"
if [ -z "$deb" ]; then
    note "downloading $pkg"
    (cd "$cache/debs" && apt-get download "$pkg" >/dev/null 2>&1) || die "apt-get download $pkg failed"
    deb="$(ls "$cache/debs/${pkg}"_*.deb | head -n 1)"
fi
kroot="$cache/kernel/$(basename "$deb" .deb)"
if [ ! -e "$kroot/.unpacked" ]; then
    note "unpacking $(basename "$deb")"
    rm -rf "$kroot"
    mkdir -p "$kroot"
    # Only the kernel, the module indexes and the media drivers (vivid's
    # whole chain lives under drivers/media): a tenth of the package. The
    # patterns for the other module folder do not match: tar complains.
    dpkg-deb --fsys-tarfile "$deb" |
        tar -x -C "$kroot" --wildcards './boot/vmlinuz-*' \
            './lib/modules/*/modules.*' './lib/modules/*/kernel/drivers/media/*' \
            './usr/lib/modules/*/modules.*' './usr/lib/modules/*/kernel/drivers/media/*' \
            2>/dev/null || true
    ls "$kroot"/boot/vmlinuz-* >/dev/null 2>&1 || die "no vmlinuz unpacked from $deb"
    # Newer Debian kernels install modules under /usr/lib/modules.
    if [ ! -d "$kroot/lib/modules" ] && [ -d "$kroot/usr/lib/modules" ]; then
        ln -s usr/lib "$kroot/lib"
    fi
    touch "$kroot/.unpacked"
fi
kver="$(ls "$kroot/lib/modules" | head -n 1)"
[ -n "$kver" ] || die "no modules in $deb"
vmlinuz="$(ls "$kroot"/boot/vmlinuz-* | head -n 1)"
[ -f "$vmlinuz" ] || die "no vmlinuz in $deb"
if [ ! -e "$kroot/.depmod" ]; then
    depmod -b "$kroot" "$kver" || die "depmod failed"
    touch "$kroot/.depmod"
fi
chain="$(modprobe -d "$kroot" -S "$kver" --show-depends vivid)" || die "modprobe --show-depends vivid failed"

# --- the initramfs ------------------------------------------------------
ird="$cache/initramfs"
rm -rf "$ird"
mkdir -p "$ird"/{bin,dev,proc,sys,tmp,out,lib/modules,usr/bin}
cp /bin/busybox "$ird/bin/busybox"
cp "$here/init.sh" "$ird/init"
chmod 755 "$ird/init"
: >"$ird/lib/modules/order"
n=0
while read -r verb path _; do
    [ "$verb" = insmod ] || continue
    n=$((n + 1))
    name="$(printf '%02d' $n)-$(basename "$path" | sed 's/\.ko.*$//').ko"
    case "$path" in
        *.ko) cp "$path" "$ird/lib/modules/$name" ;;
        *.ko.xz) xz -dc "$path" >"$ird/lib/modules/$name" ;;
        *.ko.zst) zstd -qdc "$path" >"$ird/lib/modules/$name" ;;
        *.ko.gz) gzip -dc "$path" >"$ird/lib/modules/$name" ;;
        *) die "unknown module file $path" ;;
    esac
    echo "$name" >>"$ird/lib/modules/order"
done <<<"$chain"
tail -n 1 "$ird/lib/modules/order" | grep -q vivid || die "vivid is not the last module of the chain: $chain"
strip -o "$ird/usr/bin/quadmark" "$bin" 2>/dev/null || cp "$bin" "$ird/usr/bin/quadmark"
strip -o "$ird/usr/bin/v4l2_grab" "$grab" 2>/dev/null || cp "$grab" "$ird/usr/bin/v4l2_grab"
ln -s ../usr/bin/quadmark "$ird/bin/quadmark"
ln -s ../usr/bin/v4l2_grab "$ird/bin/v4l2_grab"
# The binaries' shared libraries, at the paths the dynamic linker looks.
for lib in $( (ldd "$bin"; ldd "$grab") | grep -o '/[^ ]*' | sort -u); do
    mkdir -p "$ird$(dirname "$lib")"
    cp -L "$lib" "$ird$lib"
done
(cd "$ird" && find . | cpio -o -H newc --quiet) >"$cache/initramfs.cpio" || die "cpio failed"
note "initramfs: $(du -h "$cache/initramfs.cpio" | cut -f1), $n modules, kernel $kver"

# --- boot ---------------------------------------------------------------
out="$cache/out"
rm -rf "$out"
mkdir -p "$out/vm"
t_boot=$(date +%s)
set +e
timeout "$boot_timeout" qemu-system-x86_64 -accel tcg -cpu max -smp 2 -m 1G \
    -nographic -no-reboot -nic none \
    -kernel "$vmlinuz" -initrd "$cache/initramfs.cpio" \
    -append "console=ttyS0 quiet loglevel=3 panic=-1 rdinit=/init qmvm.frames=$frames" \
    -serial mon:stdio -serial "file:$out/results.tar" \
    </dev/null >"$out/console.log" 2>&1
qrc=$?
set -e
t_end=$(date +%s)
tr -d '\r' <"$out/console.log" | grep 'QMVM:' >&2 || true
[ $qrc -eq 0 ] || die "qemu exited with $qrc after $((t_end - t_boot)) s (124: timeout); console: $out/console.log"
grep -q 'QMVM: END' "$out/console.log" || die "the VM did not finish; console: $out/console.log"
tar -xf "$out/results.tar" -C "$out/vm" 2>/dev/null || die "cannot unpack the VM's results ($out/results.tar)"

# --- checks -------------------------------------------------------------
python3 "$here/check.py" "$out/vm" "$frames" || die "checks failed (files in $out/vm)"
note "passed: boot+run $((t_end - t_boot)) s (VM uptime $(cat "$out/vm/uptime") s), whole script $((t_end - t_start)) s"
