#!/usr/bin/env bash
# Proves the no_std build of both cores, and that the proof can fail: it injects `std` and then
# `alloc` into each core's lib.rs (in a scratch copy) and expects the check to fail each time.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
echo "nostd-check: protocol + firmware without std or alloc"
cargo check --quiet --manifest-path nostd-check/Cargo.toml

[ "${1:-}" = "--prove-it-can-fail" ] || exit 0
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
cp -r protocol firmware nostd-check Cargo.toml "$scratch"/
export CARGO_TARGET_DIR="$root/target/nostd-negative"
# Control: the untouched scratch copy passes, so a failure below is the injection's doing.
cargo check --quiet --manifest-path "$scratch/nostd-check/Cargo.toml"
for lib in protocol/src/lib.rs firmware/src/lib.rs; do
  for inject in 'extern crate std; pub fn _leak() -> std::string::String { std::string::String::new() }' \
                'extern crate alloc; pub fn _leak() -> alloc::boxed::Box<u8> { alloc::boxed::Box::new(1) }'; do
    cp "$root/$lib" "$scratch/$lib"
    printf '\n%s\n' "$inject" >> "$scratch/$lib"
    case "$inject" in
      *"crate std"*) want='duplicate lang item `panic_impl`' ;;
      *) want='no global memory allocator' ;;
    esac
    if out=$(cargo check --quiet --manifest-path "$scratch/nostd-check/Cargo.toml" 2>&1); then
      echo "nostd-check FAILED TO FAIL with '$inject' in $lib" >&2
      exit 1
    fi
    if ! grep -qF "$want" <<<"$out"; then
      echo "nostd-check failed for another reason than '$want':" >&2
      echo "$out" >&2
      exit 1
    fi
    echo "  ok: the check fails with ${inject%%;*} in $lib"
    cp "$root/$lib" "$scratch/$lib"
  done
done
