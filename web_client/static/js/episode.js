// Reader for server/core/episode_format.py files (for the staff page's per-episode plots).
//
// record := u32 LE payload length | u32 LE CRC32 of payload | msgpack payload; the first record
// is the header, then "ticks" blocks of column arrays (openpi ndarray layout), then a footer.
// Like the Python reader, reading stops at the first short or corrupt record (a torn write).

import { decode } from "./msgpack.js";

export class EpisodeFormatError extends Error {}

const CRC_TABLE = (() => {
  const table = new Uint32Array(256);
  for (let n = 0; n < 256; n++) {
    let c = n;
    for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
    table[n] = c >>> 0;
  }
  return table;
})();

export function crc32(bytes) {
  let c = 0xffffffff;
  for (let i = 0; i < bytes.length; i++) c = CRC_TABLE[(c ^ bytes[i]) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}

const TYPED_FROM_DTYPE = {
  "<f8": Float64Array, "<f4": Float32Array, "<i8": BigInt64Array, "<i4": Int32Array, "<i2": Int16Array,
  "|i1": Int8Array, "|u1": Uint8Array, "<u2": Uint16Array, "<u4": Uint32Array, "<u8": BigUint64Array,
  "|b1": Uint8Array,
};

/** An openpi ndarray map -> {dtype, shape, data (typed array, C order)}. */
export function ndarrayFromWire(obj) {
  const Typed = TYPED_FROM_DTYPE[obj.dtype];
  if (!Typed) throw new EpisodeFormatError(`unsupported dtype ${obj.dtype}`);
  const shape = obj.shape.map(Number);
  const n = shape.reduce((a, b) => a * b, 1);
  const bytes = obj.data;
  if (!(bytes instanceof Uint8Array) || bytes.length !== n * Typed.BYTES_PER_ELEMENT) {
    throw new EpisodeFormatError(`ndarray data does not match shape ${shape} and dtype ${obj.dtype}`);
  }
  const copy = bytes.slice(); // aligned copy
  return { dtype: obj.dtype, shape, data: new Typed(copy.buffer, 0, n) };
}

function convertArrays(value) {
  if (value && typeof value === "object" && !(value instanceof Uint8Array)) {
    if (value.__ndarray__ === true) return ndarrayFromWire(value);
    if (value.__npgeneric__ === true) return value.data;
    if (Array.isArray(value)) return value.map(convertArrays);
    const out = {};
    for (const [k, v] of Object.entries(value)) out[k] = convertArrays(v);
    return out;
  }
  return value;
}

/** Row `t` of a (T, G) column as a plain array. */
export function row(column, t) {
  const width = column.shape.length > 1 ? column.shape[1] : 1;
  return Array.from(column.data.subarray(t * width, (t + 1) * width), Number);
}

/**
 * Parse an episode file. Returns {header, footer (null if interrupted), nTicks, columns} where
 * columns concatenate every block's arrays ({shape, data}); observations are dropped.
 */
export function parseEpisode(buffer) {
  const bytes = buffer instanceof Uint8Array ? buffer : new Uint8Array(buffer);
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  let pos = 0;
  let header = null;
  let footer = null;
  const blocks = [];
  while (pos + 8 <= bytes.length) {
    const length = view.getUint32(pos, true);
    const crc = view.getUint32(pos + 4, true);
    if (pos + 8 + length > bytes.length) break;
    const body = bytes.subarray(pos + 8, pos + 8 + length);
    if (crc32(body) !== crc) break;
    const record = convertArrays(decode(body));
    pos += 8 + length;
    if (record.kind === "header") header = record;
    else if (record.kind === "ticks") blocks.push(record);
    else if (record.kind === "footer") footer = record;
  }
  if (header === null) throw new EpisodeFormatError("no header record: not an episode file");
  const columns = {};
  const names = blocks.length ? Object.keys(blocks[0]).filter((k) => k !== "kind" && k !== "observation") : [];
  for (const name of names) {
    const parts = blocks.map((b) => b[name]);
    const total = parts.reduce((a, p) => a + p.data.length, 0);
    const data = new parts[0].data.constructor(total);
    let offset = 0;
    for (const p of parts) {
      data.set(p.data, offset);
      offset += p.data.length;
    }
    const rows = parts.reduce((a, p) => a + p.shape[0], 0);
    columns[name] = { dtype: parts[0].dtype, shape: [rows, ...parts[0].shape.slice(1)], data };
  }
  const nTicks = columns.tick ? columns.tick.shape[0] : 0;
  return { header, footer, nTicks, columns, truncatedBytes: bytes.length - pos };
}
