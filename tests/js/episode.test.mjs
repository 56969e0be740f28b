import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import test from "node:test";

import { crc32, EpisodeFormatError, parseEpisode, row } from "../../web_client/static/js/episode.js";

const fixture = JSON.parse(readFileSync(new URL("./fixtures/episode_small.json", import.meta.url)));
const bytes = new Uint8Array(Buffer.from(fixture.hex, "hex"));

test("crc32 matches zlib's", () => {
  assert.equal(crc32(new TextEncoder().encode("123456789")), 0xcbf43926);
});

test("reads a Python-written episode: header, both tick blocks, footer", () => {
  const ep = parseEpisode(bytes);
  assert.equal(ep.header.episode_id, "fixture");
  assert.deepEqual(ep.header.group_names, ["xy", "z", "rot"]);
  assert.equal(ep.nTicks, fixture.expected.n_ticks);
  assert.equal(ep.footer.reason, fixture.expected.reason);
  assert.deepEqual(ep.columns.alpha.shape, [5, 3]);
  fixture.expected.alpha.forEach((alpha, t) => assert.deepEqual(row(ep.columns.alpha, t), alpha));
  assert.deepEqual(row(ep.columns.intervening, 2), [1, 0, 1]);
  assert.equal(ep.truncatedBytes, 0);
});

test("a torn last record is dropped like the Python reader does", () => {
  const ep = parseEpisode(bytes.subarray(0, bytes.length - 3));
  assert.equal(ep.footer, null);
  assert.equal(ep.nTicks, 5);
  assert.ok(ep.truncatedBytes > 0);
  const corrupt = bytes.slice();
  corrupt[corrupt.length - 1] ^= 0xff;
  assert.equal(parseEpisode(corrupt).footer, null);
});

test("a file without a header is refused", () => {
  assert.throws(() => parseEpisode(new Uint8Array([1, 2, 3])), EpisodeFormatError);
});
