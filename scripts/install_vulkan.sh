#!/usr/bin/env bash
# Bring a Vulkan device SAPIEN accepts onto a CPU-only Debian 12 machine, without touching the
# system's packages: lavapipe from Mesa 25 (bookworm-backports), unpacked into third_party/vulkan/.
#
# Why: SAPIEN needs a Vulkan device even for state observations; Debian 12's own lavapipe (Mesa
# 22.3) lacks descriptorBindingPartiallyBound and is rejected. The Vulkan loader itself is not
# needed: SAPIEN falls back to its builtin libvulkan when the system has none (checked).
#
# How: a private APT_CONFIG (own sources list, lists and cache folders under third_party/vulkan/apt)
# whose one source line reuses the archive URI of this machine's Debian sources with the suite
# bookworm-backports; `apt-get download` the packages; `dpkg-deb -x` each into
# third_party/vulkan/root; write an ICD json pointing at libvulkan_lvp.so.
# recast_rl/envs/vulkan.py sets VK_ICD_FILENAMES and LD_LIBRARY_PATH from that folder.
#
# Idempotent: does nothing when the ICD json and its library exist. FORCE=1 reinstalls.
set -euo pipefail

ROOT_DIR="$(cd "$(dirname "$0")/.." && pwd)"
VK_DIR="${RECAST_VULKAN_DIR:-$ROOT_DIR/third_party/vulkan}"
ROOTFS="$VK_DIR/root"
LIB_DIR="$ROOTFS/usr/lib/x86_64-linux-gnu"
ICD_JSON="$VK_DIR/lvp_icd.json"
SUITE="bookworm-backports"
# lavapipe's own package plus the libraries its libvulkan_lvp.so links that Debian 12 lacks or has
# too old (found with `ldd libvulkan_lvp.so`; see the check at the end).
PACKAGES=(mesa-vulkan-drivers libdrm2 libdrm-amdgpu1)

if [[ -z "${FORCE:-}" && -f "$ICD_JSON" && -f "$LIB_DIR/libvulkan_lvp.so" ]]; then
    echo "install_vulkan: lavapipe already in $VK_DIR (FORCE=1 to reinstall)"
    exit 0
fi

for tool in apt-get dpkg-deb; do
    command -v "$tool" >/dev/null || { echo "install_vulkan: '$tool' not found; this script needs Debian/Ubuntu apt tools" >&2; exit 1; }
done

# The archive URI and keyring come from this machine's own configuration, never from this file.
SOURCES=/etc/apt/sources.list.d/debian.sources
URI=""
KEYRING=""
if [[ -f "$SOURCES" ]]; then
    # deb822: take the stanza whose Suites include plain "bookworm".
    read -r URI KEYRING < <(awk '
        BEGIN { RS=""; FS="\n" }
        {
            uri=""; suites=""; key="";
            for (i = 1; i <= NF; i++) {
                if ($i ~ /^URIs:/)      { sub(/^URIs:[ \t]*/, "", $i); split($i, u, /[ \t]+/); uri=u[1] }
                if ($i ~ /^Suites:/)    { sub(/^Suites:[ \t]*/, "", $i); suites=" " $i " " }
                if ($i ~ /^Signed-By:/) { sub(/^Signed-By:[ \t]*/, "", $i); key=$i }
            }
            if (uri != "" && suites ~ / bookworm /) { print uri, key; exit }
        }' "$SOURCES") || true
fi
if [[ -z "$URI" && -f /etc/apt/sources.list ]]; then
    URI="$(awk '$1 == "deb" && $0 ~ / bookworm / { for (i = 2; i <= NF; i++) if ($i ~ /^[a-z]+:\/\//) { print $i; exit } }' /etc/apt/sources.list)"
fi
if [[ -z "$URI" ]]; then
    echo "install_vulkan: found no Debian 'bookworm' source in $SOURCES or /etc/apt/sources.list;" \
         "expected a Debian 12 machine whose apt sources list the bookworm suite" >&2
    exit 1
fi
KEYRING="${KEYRING:-/usr/share/keyrings/debian-archive-keyring.gpg}"

APT_DIR="$VK_DIR/apt"
mkdir -p "$APT_DIR/lists/partial" "$APT_DIR/cache/archives/partial" "$APT_DIR/sources.d" "$APT_DIR/debs"
echo "deb [signed-by=$KEYRING] $URI $SUITE main" > "$APT_DIR/sources.list"
cat > "$APT_DIR/apt.conf" <<CONF
Dir::Etc::SourceList "$APT_DIR/sources.list";
Dir::Etc::SourceParts "$APT_DIR/sources.d";
Dir::State::Lists "$APT_DIR/lists";
Dir::Cache "$APT_DIR/cache";
APT::Sandbox::User "root";
CONF
export APT_CONFIG="$APT_DIR/apt.conf"

echo "install_vulkan: apt-get update ($SUITE, private lists in $APT_DIR)"
apt-get update -qq
cd "$APT_DIR/debs"
rm -f ./*.deb
# `/$SUITE` selects the backports build even where the machine's own suite has the package.
apt-get download -qq "${PACKAGES[@]/%//$SUITE}"

rm -rf "$ROOTFS"
mkdir -p "$ROOTFS"
for deb in ./*.deb; do
    dpkg-deb -x "$deb" "$ROOTFS"
done
[[ -f "$LIB_DIR/libvulkan_lvp.so" ]] || { echo "install_vulkan: $LIB_DIR/libvulkan_lvp.so missing after unpacking" >&2; exit 1; }

cat > "$ICD_JSON" <<JSON
{
    "file_format_version": "1.0.0",
    "ICD": {
        "library_path": "$LIB_DIR/libvulkan_lvp.so",
        "api_version": "1.3.0"
    }
}
JSON

missing="$(LD_LIBRARY_PATH="$LIB_DIR${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ldd "$LIB_DIR/libvulkan_lvp.so" | grep 'not found' || true)"
if [[ -n "$missing" ]]; then
    echo "install_vulkan: libvulkan_lvp.so still lacks libraries:" >&2
    echo "$missing" >&2
    echo "install_vulkan: they come from the machine's own suite; mesa-vulkan-drivers depends on:" >&2
    apt-cache show "mesa-vulkan-drivers/$SUITE" | awk '/^Depends:/ { sub(/^Depends: /, ""); print; exit }' >&2
    echo "install_vulkan: install the missing ones with the system apt-get, then rerun" >&2
    exit 1
fi
echo "install_vulkan: lavapipe ready: VK_ICD_FILENAMES=$ICD_JSON LD_LIBRARY_PATH=$LIB_DIR"
