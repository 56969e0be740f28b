import assert from "node:assert/strict";
import test from "node:test";

import { CLOSE_SESSION_ENDED, OperatorLink } from "../../web_client/static/js/connection.js";

/** A stand-in for the browser's WebSocket: records instances; the test closes them by hand. */
class FakeSocket {
  static OPEN = 1;
  static instances = [];
  constructor(url) {
    this.url = url;
    this.readyState = FakeSocket.OPEN;
    FakeSocket.instances.push(this);
  }
  close() {}
}

function linkWithStatuses() {
  FakeSocket.instances = [];
  globalThis.WebSocket = FakeSocket;
  const statuses = [];
  const link = new OperatorLink("ws://test/ws/operator?token=t", { onStatus: (s) => statuses.push(s) });
  link.connect();
  return { link, statuses };
}

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

test("a session ended by the server (4401) is shown with its reason and not retried", async () => {
  const { link, statuses } = linkWithStatuses();
  const reason = "operator session revoked: ask lab staff for a new link";
  FakeSocket.instances[0].onclose({ code: CLOSE_SESSION_ENDED, reason });
  assert.deepEqual(statuses.at(-1), { state: "refused", detail: reason });
  assert.equal(link.refused, true);
  await sleep(700); // past the first reconnect backoff (500 ms)
  assert.equal(FakeSocket.instances.length, 1);
});

test("a dropped socket (1006) is retried", async () => {
  const { link, statuses } = linkWithStatuses();
  FakeSocket.instances[0].onclose({ code: 1006, reason: "" });
  assert.equal(statuses.at(-1).state, "closed");
  await sleep(700);
  assert.equal(FakeSocket.instances.length, 2);
  link.close();
});
