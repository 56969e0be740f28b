// The questionnaire after each trial set, built from the study's QuestionnaireSpec
// (docs/user-study.md, server.analysis.questionnaires): the weighted NASA-TLX (six 0-100
// sliders, then the 15 pairwise comparisons that give the weights, Hart and Staveland 1988),
// the paper's Likert scales (7-point items) and the study's own items. The pure parts (answers
// from the form state, completeness, the TLX score shown to nobody but the tests) run in node;
// QuestionnaireForm is the DOM glue. Scoring of record is the server's.

/** Every id the spec asks for: tlx subscales, the pairs, Likert items, study items. */
export function specItems(spec) {
  const tlx = spec.tlx ? spec.tlx.subscales.map((s) => s.id) : [];
  const pairs = spec.tlx ? spec.tlx.pairs.map((p) => pairKey(p)) : [];
  const likert = (spec.likert || []).flatMap((scale) => scale.items.map((item) => item.id));
  const items = (spec.items || []).map((item) => item.id);
  return { tlx, pairs, likert, items };
}

export function pairKey(pair) {
  return `${pair[0]}|${pair[1]}`;
}

/**
 * The QuestionnaireAnswers body from the page's state: `ratings` {subscale: 0-100},
 * `chosen` {pairKey: subscale}, `likert` {item: 1-7}, `items` {item: value}. Throws with the
 * first thing still missing or out of range (the page shows it beside the submit button).
 */
export function buildAnswers(spec, state) {
  const need = specItems(spec);
  const body = {};
  if (spec.tlx) {
    const { min, max } = spec.tlx;
    const ratings = {};
    for (const s of spec.tlx.subscales) {
      const v = state.ratings[s.id];
      if (!Number.isFinite(v)) throw new Error(`rate "${s.name}" on its slider`);
      if (v < min || v > max) throw new Error(`"${s.name}" must be between ${min} and ${max}`);
      ratings[s.id] = v;
    }
    const pairwise = spec.tlx.pairs.map((pair) => {
      const chosen = state.chosen[pairKey(pair)];
      if (!pair.includes(chosen)) throw new Error(`choose one of ${pair.map((id) => subscaleName(spec, id)).join(" / ")}`);
      return { pair: [...pair], chosen };
    });
    body.tlx = { ratings, pairwise };
  }
  body.likert = {};
  for (const scale of spec.likert || []) {
    for (const item of scale.items) {
      const v = state.likert[item.id];
      if (!Number.isInteger(v) || v < scale.min || v > scale.max) throw new Error(`answer "${item.text}"`);
      body.likert[item.id] = v;
    }
  }
  body.items = {};
  for (const item of spec.items || []) {
    const v = state.items[item.id];
    if (!Number.isInteger(v) || v < item.min || v > item.max) throw new Error(`answer "${item.text}"`);
    body.items[item.id] = v;
  }
  if (need.pairs.length && body.tlx.pairwise.length !== need.pairs.length) throw new Error("every pair needs a choice");
  return body;
}

function subscaleName(spec, id) {
  const s = spec.tlx.subscales.find((x) => x.id === id);
  return s ? s.name : id;
}

/** Weighted and raw TLX of an answers body (Hart and Staveland): weights are the comparisons won. */
export function tlxScores(answers) {
  const ratings = answers.tlx.ratings;
  const ids = Object.keys(ratings);
  const weights = Object.fromEntries(ids.map((id) => [id, 0]));
  for (const { chosen } of answers.tlx.pairwise) weights[chosen] += 1;
  const total = answers.tlx.pairwise.length;
  const weighted = ids.reduce((acc, id) => acc + weights[id] * ratings[id], 0) / total;
  const raw = ids.reduce((acc, id) => acc + ratings[id], 0) / ids.length;
  return { weighted, raw, weights };
}

// ---------------------------------------------------------------------------- DOM glue

function el(tag, attrs = {}, text = "") {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text) node.textContent = text;
  return node;
}

/** A 1..n radio row with anchors; `onPick(value)`. */
function scaleRow(name, min, max, low, high, onPick) {
  const row = el("div", { class: "likert-row", "data-item": name });
  row.appendChild(el("span", { class: "anchor" }, low));
  for (let v = min; v <= max; v++) {
    const label = el("label", { class: "likert-point" });
    const input = el("input", { type: "radio", name: `q-${name}`, value: String(v), "data-value": String(v) });
    input.addEventListener("change", () => onPick(v));
    label.append(input, document.createTextNode(String(v)));
    row.appendChild(label);
  }
  row.appendChild(el("span", { class: "anchor" }, high));
  return row;
}

/** The form in `container` for `spec`; `onSubmit(answers)` returns a promise (errors are shown). */
export class QuestionnaireForm {
  constructor(container, spec, onSubmit) {
    this.spec = spec;
    this.state = { ratings: {}, chosen: {}, likert: {}, items: {} };
    this.root = el("form", { id: "questionnaire", novalidate: "" });
    this.root.addEventListener("submit", (e) => e.preventDefault());
    container.replaceChildren(this.root);
    if (spec.tlx) this.buildTlx(spec.tlx);
    for (const scale of spec.likert || []) this.buildLikert(scale);
    if ((spec.items || []).length) this.buildItems(spec.items);
    this.error = el("p", { class: "error-text", id: "questionnaire-error" });
    const submit = el("button", { type: "button", id: "btn-questionnaire-submit" }, "Submit answers");
    submit.addEventListener("click", async () => {
      let answers;
      try {
        answers = buildAnswers(this.spec, this.state);
      } catch (err) {
        this.error.textContent = `Please ${err.message}.`;
        return;
      }
      submit.disabled = true;
      this.error.textContent = "";
      try {
        await onSubmit(answers);
      } catch (err) {
        this.error.textContent = err.message;
      } finally {
        submit.disabled = false;
      }
    });
    this.root.append(this.error, submit);
  }

  buildTlx(tlx) {
    const box = el("fieldset", { class: "tlx" });
    box.appendChild(el("legend", {}, "Workload (NASA-TLX): rate the trial set you just did"));
    for (const s of tlx.subscales) {
      const wrap = el("div", { class: "tlx-scale", "data-subscale": s.id });
      wrap.appendChild(el("h4", {}, s.name));
      wrap.appendChild(el("p", { class: "legend" }, s.question));
      const slider = el("input", { type: "range", min: String(tlx.min), max: String(tlx.max), step: String(tlx.step), id: `tlx-${s.id}` });
      const shown = el("output", {}, "not rated");
      // A slider has a value before anyone moves it: only an input event counts as a rating.
      slider.addEventListener("input", () => {
        this.state.ratings[s.id] = Number(slider.value);
        shown.textContent = slider.value;
        wrap.dataset.rated = "true";
      });
      const line = el("div", { class: "tlx-line" });
      line.append(el("span", { class: "anchor" }, s.low), slider, el("span", { class: "anchor" }, s.high), shown);
      wrap.appendChild(line);
      box.appendChild(wrap);
    }
    const pairs = el("fieldset", { class: "tlx-pairs" });
    pairs.appendChild(el("legend", {}, "For each pair, which contributed more to the workload of this set?"));
    tlx.pairs.forEach((pair) => {
      const key = pairKey(pair);
      const row = el("div", { class: "tlx-pair", "data-pair": key });
      for (const id of pair) {
        const label = el("label");
        const input = el("input", { type: "radio", name: `pair-${key}`, value: id, "data-choice": id });
        input.addEventListener("change", () => {
          this.state.chosen[key] = id;
        });
        label.append(input, document.createTextNode(subscaleName(this.spec, id)));
        row.appendChild(label);
      }
      pairs.appendChild(row);
    });
    this.root.append(box, pairs);
  }

  buildLikert(scale) {
    const box = el("fieldset", { class: "likert", "data-scale": scale.id });
    box.appendChild(el("legend", {}, scale.name));
    for (const item of scale.items) {
      box.appendChild(el("p", { class: "likert-text" }, item.text));
      box.appendChild(
        scaleRow(item.id, scale.min, scale.max, scale.low_anchor, scale.high_anchor, (v) => {
          this.state.likert[item.id] = v;
        }),
      );
    }
    this.root.appendChild(box);
  }

  buildItems(items) {
    const box = el("fieldset", { class: "likert items" });
    box.appendChild(el("legend", {}, "A few more questions"));
    for (const item of items) {
      box.appendChild(el("p", { class: "likert-text" }, item.text));
      box.appendChild(
        scaleRow(item.id, item.min, item.max, item.low_anchor, item.high_anchor, (v) => {
          this.state.items[item.id] = v;
        }),
      );
    }
    this.root.appendChild(box);
  }
}
