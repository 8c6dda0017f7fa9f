#!/bin/busybox sh
# /init of the vivid test VM (see run.sh): load vivid, run `quadmark stream`
# on its capture device in several pixel formats and the bad-input cases,
# send the results to the host as a tar archive on the second serial port
# (/dev/ttyS1), power off. Runs under busybox sh.

/bin/busybox mkdir -p /proc /sys /dev /tmp /out
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
echo 1 >/proc/sys/kernel/printk

say() { echo "QMVM: $*"; }
# Lines in a file so far (0 before it exists).
lines() { if [ -e "$1" ]; then wc -l <"$1"; else echo 0; fi; }
uptime_s() { cut -d' ' -f1 /proc/uptime; }

say "booted in $(uptime_s) s, kernel $(uname -r)"
frames=$(sed -n 's/.*qmvm.frames=\([0-9]*\).*/\1/p' /proc/cmdline)
[ -n "$frames" ] || frames=40

# The module chain, in the order `modprobe --show-depends vivid` gave; the
# last one is vivid. One capture (video0) and one output (video1) node, one
# webcam input; no error-injection controls.
vivid_opts="n_devs=1 node_types=0x101 num_inputs=1 input_types=0x0 num_outputs=1 output_types=0x0 no_error_inj=1"
while read -r ko; do
    case "$ko" in
        *vivid.ko) opts="$vivid_opts" ;;
        *) opts="" ;;
    esac
    # shellcheck disable=SC2086
    insmod "/lib/modules/$ko" $opts || say "ERROR insmod $ko failed"
done </lib/modules/order
say "modules loaded at $(uptime_s) s: $(ls /dev/video* 2>/dev/null | tr '\n' ' ')"
for n in /sys/class/video4linux/video*; do
    [ -e "$n/name" ] && say "$(basename "$n"): $(cat "$n/name")"
done

# One stream run: NAME SOURCE [more arguments]. Writes NAME.jsonl (stdout),
# NAME.err (stderr), NAME.rc (exit status), NAME.time (seconds).
run() {
    name=$1
    shift
    t0=$(uptime_s)
    quadmark stream "$@" >"/out/$name.jsonl" 2>"/out/$name.err"
    echo $? >"/out/$name.rc"
    t1=$(uptime_s)
    echo "$t0 $t1" >"/out/$name.time"
    say "$name: rc $(cat "/out/$name.rc"), $(wc -l <"/out/$name.jsonl") lines in $t0..$t1 s: $(grep -e 'whole run' -e 'error' "/out/$name.err" | tail -n 1)"
}

dev=/dev/video0

# Every pixel format this program reads, with rows padded by 64 bytes:
# the last of 2 frames as PGM and the layout the driver reported.
for f in GREY YUYV YVYU UYVY VYUY NV12 NV21 NV16 NV61 NV24 NV42 YU12 YV12 422P; do
    case $f in
        YUYV | YVYU | UYVY | VYUY) bpl=1344 ;;
        *) bpl=704 ;;
    esac
    v4l2_grab "$dev,format=$f,size=640x360,bytesperline=$bpl,fps=30" "/out/grab-$f" 2 >"/out/grab-$f.txt" 2>"/out/grab-$f.err"
    echo $? >"/out/grab-$f.rc"
    say "grab $f: $(cat "/out/grab-$f.txt") $(tail -n 1 "/out/grab-$f.err")"
done
common="--frames $frames --d-min 16 --d-max 48"
# quadmark stream in GREY and two YUV formats, each with a stride the
# driver is asked to pad rows to (vivid keeps a bytesperline above the
# minimum it is given). 320x180 (vivid's smallest webcam size): under
# software emulation a frame takes about a second.
# shellcheck disable=SC2086
run grey "$dev,format=GREY,size=320x180,bytesperline=384,fps=30" $common --stats /out/grey.stats.json
# shellcheck disable=SC2086
run yuyv "$dev,format=YUYV,size=320x180,bytesperline=704,fps=30" $common --stats /out/yuyv.stats.json
# shellcheck disable=SC2086
run nv12 "$dev,format=NV12,size=320x180,bytesperline=384,fps=30" $common --stats /out/nv12.stats.json
# Automatic choice (GREY), the driver's own stride.
# shellcheck disable=SC2086
run auto "$dev,size=320x180" --frames 5 --d-min 16 --d-max 48

# Bad input: no such device; a device that cannot capture (vivid's output
# node); a device another process is streaming from.
run missing /dev/video9 --frames 5
run notcapture /dev/video1 --frames 5
: >/out/holder.jsonl
quadmark stream "$dev,format=GREY,size=320x180" --frames 100000 --d-min 16 --d-max 24 >>/out/holder.jsonl 2>/out/holder.err &
holder=$!
i=0
while [ "$(lines /out/holder.jsonl)" -lt 2 ] && [ $i -lt 300 ]; do sleep 0.1; i=$((i + 1)); done
run busy "$dev,format=GREY,size=320x180" --frames 5
kill "$holder" 2>/dev/null
wait "$holder" 2>/dev/null

# A disconnect in the middle of a stream: unbind the vivid instance once
# frames flow. The frames before it must be on stdout.
: >/out/disconnect.jsonl
(
    quadmark stream "$dev,format=GREY,size=320x180" --frames 100000 --d-min 16 --d-max 24 \
        --stats /out/disconnect.stats.json >>/out/disconnect.jsonl 2>/out/disconnect.err
    echo $? >/out/disconnect.rc
) &
runner=$!
i=0
while [ "$(lines /out/disconnect.jsonl)" -lt 5 ] && [ $i -lt 300 ]; do sleep 0.1; i=$((i + 1)); done
say "disconnect: unbinding vivid after $(lines /out/disconnect.jsonl) frames"
echo vivid.0 >/sys/bus/platform/drivers/vivid/unbind || say "ERROR unbind failed"
i=0
while [ ! -e /out/disconnect.rc ] && [ $i -lt 200 ]; do sleep 0.1; i=$((i + 1)); done
[ -e /out/disconnect.rc ] || { say "ERROR stream did not end after the disconnect"; kill -9 "$runner"; echo 124 >/out/disconnect.rc; }
say "disconnect: rc $(cat /out/disconnect.rc), $(lines /out/disconnect.jsonl) lines, $(tail -n 1 /out/disconnect.err)"

uptime_s >/out/uptime
say "done at $(uptime_s) s, sending results"
stty -F /dev/ttyS1 raw -echo 2>/dev/null
tar -cf /dev/ttyS1 -C /out .
sync
say "END"
poweroff -f
