// Minimal msgpack codec for the operator page (no dependencies, no build step).
//
// Written here rather than vendored: the page needs ~150 lines of the spec (nil, bool, ints,
// float64, str, bin, array, map), and encoding must match Python's `msgpack.packb(...,
// use_bin_type=True)` byte for byte (tests/js/test_msgpack.mjs checks it against fixtures the
// Python protocol produced). JavaScript numbers carry no int/float distinction, so a value that
// Python encodes as a float is wrapped with `f64(x)`; plain integer-valued numbers encode as
// the smallest msgpack integer, other numbers as float64.

export class Float64 {
  constructor(value) {
    this.value = Number(value);
  }
}

/** Mark a number to be encoded as a msgpack float64 (Python float). */
export function f64(value) {
  return new Float64(value);
}

export class MsgpackError extends Error {}

const textEncoder = new TextEncoder();
const textDecoder = new TextDecoder("utf-8", { fatal: true });

class Writer {
  constructor() {
    this.buf = new Uint8Array(128);
    this.view = new DataView(this.buf.buffer);
    this.pos = 0;
  }
  ensure(n) {
    if (this.pos + n <= this.buf.length) return;
    let size = this.buf.length * 2;
    while (size < this.pos + n) size *= 2;
    const next = new Uint8Array(size);
    next.set(this.buf.subarray(0, this.pos));
    this.buf = next;
    this.view = new DataView(next.buffer);
  }
  u8(v) { this.ensure(1); this.view.setUint8(this.pos, v); this.pos += 1; }
  u16(v) { this.ensure(2); this.view.setUint16(this.pos, v); this.pos += 2; }
  u32(v) { this.ensure(4); this.view.setUint32(this.pos, v); this.pos += 4; }
  i8(v) { this.ensure(1); this.view.setInt8(this.pos, v); this.pos += 1; }
  i16(v) { this.ensure(2); this.view.setInt16(this.pos, v); this.pos += 2; }
  i32(v) { this.ensure(4); this.view.setInt32(this.pos, v); this.pos += 4; }
  f64(v) { this.ensure(8); this.view.setFloat64(this.pos, v); this.pos += 8; }
  u64(v) { this.ensure(8); this.view.setBigUint64(this.pos, BigInt(v)); this.pos += 8; }
  i64(v) { this.ensure(8); this.view.setBigInt64(this.pos, BigInt(v)); this.pos += 8; }
  bytes(b) { this.ensure(b.length); this.buf.set(b, this.pos); this.pos += b.length; }
  result() { return this.buf.slice(0, this.pos); }
}

function writeInt(w, v) {
  if (v >= 0) {
    if (v < 0x80) w.u8(v);
    else if (v < 0x100) { w.u8(0xcc); w.u8(v); }
    else if (v < 0x10000) { w.u8(0xcd); w.u16(v); }
    else if (v < 0x100000000) { w.u8(0xce); w.u32(v); }
    else { w.u8(0xcf); w.u64(v); }
  } else if (v >= -32) w.i8(v);
  else if (v >= -0x80) { w.u8(0xd0); w.i8(v); }
  else if (v >= -0x8000) { w.u8(0xd1); w.i16(v); }
  else if (v >= -0x80000000) { w.u8(0xd2); w.i32(v); }
  else { w.u8(0xd3); w.i64(v); }
}

function writeLength(w, n, fix, fixMax, c8, c16, c32) {
  if (n <= fixMax && fix !== null) w.u8(fix | n);
  else if (n < 0x100 && c8 !== null) { w.u8(c8); w.u8(n); }
  else if (n < 0x10000) { w.u8(c16); w.u16(n); }
  else { w.u8(c32); w.u32(n); }
}

function write(w, value) {
  if (value === null || value === undefined) w.u8(0xc0);
  else if (value === false) w.u8(0xc2);
  else if (value === true) w.u8(0xc3);
  else if (value instanceof Float64) {
    w.u8(0xcb);
    w.f64(value.value);
  } else if (typeof value === "number") {
    if (Number.isSafeInteger(value)) writeInt(w, value);
    else { w.u8(0xcb); w.f64(value); }
  } else if (typeof value === "bigint") {
    writeInt(w, Number.isSafeInteger(Number(value)) ? Number(value) : value);
  }
  else if (typeof value === "string") {
    const b = textEncoder.encode(value);
    writeLength(w, b.length, 0xa0, 31, 0xd9, 0xda, 0xdb);
    w.bytes(b);
  } else if (value instanceof Uint8Array) {
    writeLength(w, value.length, null, -1, 0xc4, 0xc5, 0xc6);
    w.bytes(value);
  } else if (Array.isArray(value)) {
    writeLength(w, value.length, 0x90, 15, null, 0xdc, 0xdd);
    for (const item of value) write(w, item);
  } else if (value instanceof Map) {
    writeLength(w, value.size, 0x80, 15, null, 0xde, 0xdf);
    for (const [k, v] of value) { write(w, k); write(w, v); }
  } else if (typeof value === "object") {
    const keys = Object.keys(value);
    writeLength(w, keys.length, 0x80, 15, null, 0xde, 0xdf);
    for (const k of keys) { write(w, k); write(w, value[k]); }
  } else {
    throw new MsgpackError(`cannot encode ${typeof value}`);
  }
}

/** Encode a value; object keys are written in insertion order (as Python dicts are). */
export function encode(value) {
  const w = new Writer();
  write(w, value);
  return w.result();
}

class Reader {
  constructor(bytes) {
    this.bytes = bytes;
    this.view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    this.pos = 0;
  }
  need(n) {
    if (this.pos + n > this.bytes.length) throw new MsgpackError("truncated msgpack data");
  }
  u8() { this.need(1); return this.view.getUint8(this.pos++); }
  take(n) { this.need(n); const out = this.bytes.subarray(this.pos, this.pos + n); this.pos += n; return out; }
  num(getter, n) { this.need(n); const v = this.view[getter](this.pos); this.pos += n; return v; }
}

function bigToNumber(v) {
  return v >= BigInt(Number.MIN_SAFE_INTEGER) && v <= BigInt(Number.MAX_SAFE_INTEGER) ? Number(v) : v;
}

function readStr(r, n) {
  try {
    return textDecoder.decode(r.take(n));
  } catch (err) {
    if (err instanceof MsgpackError) throw err;
    throw new MsgpackError("invalid UTF-8 in msgpack string");
  }
}

function bytesKey(bytes) {
  try {
    return textDecoder.decode(bytes);
  } catch {
    throw new MsgpackError("a bytes map key must be UTF-8");
  }
}

function readArray(r, n, depth) {
  const out = new Array(n);
  for (let i = 0; i < n; i++) out[i] = read(r, depth + 1);
  return out;
}

function readMap(r, n, depth) {
  const out = {};
  for (let i = 0; i < n; i++) {
    let k = read(r, depth + 1);
    if (k instanceof Uint8Array) k = bytesKey(k); // openpi's ndarray maps use bytes keys
    if (typeof k !== "string" && typeof k !== "number") throw new MsgpackError("map keys must be str, bytes or int");
    out[k] = read(r, depth + 1);
  }
  return out;
}

function read(r, depth) {
  if (depth > 64) throw new MsgpackError("msgpack nesting too deep");
  const b = r.u8();
  if (b < 0x80) return b;
  if (b < 0x90) return readMap(r, b & 0x0f, depth);
  if (b < 0xa0) return readArray(r, b & 0x0f, depth);
  if (b < 0xc0) return readStr(r, b & 0x1f);
  if (b >= 0xe0) return b - 0x100;
  switch (b) {
    case 0xc0: return null;
    case 0xc2: return false;
    case 0xc3: return true;
    case 0xc4: return r.take(r.u8()).slice();
    case 0xc5: return r.take(r.num("getUint16", 2)).slice();
    case 0xc6: return r.take(r.num("getUint32", 4)).slice();
    case 0xca: return r.num("getFloat32", 4);
    case 0xcb: return r.num("getFloat64", 8);
    case 0xcc: return r.u8();
    case 0xcd: return r.num("getUint16", 2);
    case 0xce: return r.num("getUint32", 4);
    case 0xcf: return bigToNumber(r.num("getBigUint64", 8));
    case 0xd0: return r.num("getInt8", 1);
    case 0xd1: return r.num("getInt16", 2);
    case 0xd2: return r.num("getInt32", 4);
    case 0xd3: return bigToNumber(r.num("getBigInt64", 8));
    case 0xd9: return readStr(r, r.u8());
    case 0xda: return readStr(r, r.num("getUint16", 2));
    case 0xdb: return readStr(r, r.num("getUint32", 4));
    case 0xdc: return readArray(r, r.num("getUint16", 2), depth);
    case 0xdd: return readArray(r, r.num("getUint32", 4), depth);
    case 0xde: return readMap(r, r.num("getUint16", 2), depth);
    case 0xdf: return readMap(r, r.num("getUint32", 4), depth);
    default: throw new MsgpackError(`unsupported msgpack byte 0x${b.toString(16)}`);
  }
}

/** Decode one msgpack value; maps become plain objects, bin becomes Uint8Array. */
export function decode(data) {
  const bytes = data instanceof Uint8Array ? data : new Uint8Array(data);
  const r = new Reader(bytes);
  const value = read(r, 0);
  if (r.pos !== bytes.length) throw new MsgpackError("extra bytes after msgpack value");
  return value;
}
