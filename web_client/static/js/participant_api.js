// The participant API client (docs/user-study.md): the link's token is the last part of the
// page's path (`/study/<token>`), sent as a bearer token on every /api/participant/* call.
// Errors carry the server's detail (a string, or {code, message} for "station busy").

export class ParticipantApiError extends Error {
  constructor(status, detail) {
    const message = typeof detail === "string" ? detail : detail && detail.message ? detail.message : JSON.stringify(detail);
    super(message);
    this.status = status;
    this.code = detail && typeof detail === "object" && detail.code ? detail.code : "";
    this.detail = detail;
  }

  get stationBusy() {
    return this.status === 409 && this.code === "station_busy";
  }
}

/** The token of a `/study/<token>` path (or `?token=`), "" when there is none. */
export function linkToken(pathname, search = "") {
  const fromQuery = new URLSearchParams(search).get("token");
  if (fromQuery) return fromQuery;
  const parts = pathname.split("/").filter(Boolean);
  return parts.length >= 2 && parts[parts.length - 2] === "study" ? decodeURIComponent(parts[parts.length - 1]) : "";
}

export class ParticipantApi {
  constructor(token, fetchImpl = globalThis.fetch.bind(globalThis)) {
    this.token = token;
    this.fetch = fetchImpl;
  }

  async call(path, { method = "GET", body } = {}) {
    const headers = { Authorization: `Bearer ${this.token}`, Accept: "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    const response = await this.fetch(`/api/participant${path}`, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
    });
    let json = null;
    try {
      json = await response.json();
    } catch {}
    if (!response.ok) throw new ParticipantApiError(response.status, json && "detail" in json ? json.detail : response.statusText);
    return json;
  }

  state() {
    return this.call("/state");
  }

  consent(version, demographics) {
    return this.call("/consent", { method: "POST", body: { consent_version: version, agree: true, demographics } });
  }

  device(device) {
    return this.call("/device", { method: "POST", body: { device } });
  }

  session() {
    return this.call("/session", { method: "POST" });
  }

  startTrial() {
    return this.call("/trials", { method: "POST" });
  }

  stopTrial(trialId, outcome) {
    return this.call(`/trials/${encodeURIComponent(trialId)}/stop`, { method: "POST", body: { outcome } });
  }

  finishPractice() {
    return this.call("/practice/finish", { method: "POST" });
  }

  questionnaire() {
    return this.call("/questionnaire");
  }

  answer(answers) {
    return this.call("/questionnaire", { method: "POST", body: answers });
  }
}
