// The oracle's dashboard: reads the JSON routes every few seconds and draws what they say.
// Its rates and charts start from the oracle's own samples of its counters (/stats/history,
// the last hour), read once, and go on with every read since the page opened.
// No library, no build step: the charts are SVG drawn here. The page holds no secret: when a
// route answers 401 the key is asked for once and kept in this tab's sessionStorage only.
"use strict";

(() => {
  const KEY = "oracle-api-key";
  const params = new URLSearchParams(window.location.search);
  const EVERY = Math.max(0.5, Number(params.get("every")) || 2); // [s] between reads
  const WINDOW = 5 * 60; // [s] rates over the last five minutes (or since the page opened)
  const KEEP = 60 * 60; // [s] of reads the charts show: as long as /stats/history keeps
  const SOURCES = ["cache", "surrogate", "claude", "openai", "heuristic"];
  const COLORS = {
    cache: "#4c78a8", surrogate: "#72b7b2", claude: "#e45756", openai: "#f58518",
    heuristic: "#54a24b", deferred: "#b279a2", fallback: "#9d755d", calls: "#e45756",
    depth: "#4c78a8", refused: "#9d755d",
  };
  const ROUTES = {
    stats: "stats", budget: "budget", backend: "backend", swaps: "backend/swaps",
    jobs: "label?limit=10",
  };
  // [s] at least between two reads of a route: a job's progress is counted in its store.
  const SLOWEST = { jobs: Math.max(EVERY, 5) };
  const readAt = {}; // route name -> [s] when it was last read
  const SVG = "http://www.w3.org/2000/svg";

  const reads = []; // one per poll: {t, replica, answers, fallback, deferred, calls, usd, ...}
  const lastShown = {}; // panel id -> time of the figures it shows
  let asked = false; // the key was asked for once already
  let polls = 0;
  let lastAnswer = null; // [s] when some route last answered
  let history = "wanted"; // /stats/history: "wanted" until read once ("read"), or "absent"

  class RouteError extends Error {
    constructor(route, status, detail) {
      super(status === "unreachable" ? `${route} unreachable (${detail})`
        : `${route} answered ${status}: ${detail}`);
      this.route = route;
      this.status = status;
    }
  }

  // ------------------------------------------------------------------ reading

  function storedKey() {
    try { return window.sessionStorage.getItem(KEY); } catch (e) { return null; }
  }

  function askForKey(why) {
    const given = window.prompt(
      `${why}\nThe oracle's API key (X-API-Key), kept in this tab only (sessionStorage):`);
    if (!given || !given.trim()) return false;
    window.sessionStorage.setItem(KEY, given.trim());
    return true;
  }

  // After a 401 or 403: whether to try again with another key. The page asks for one by
  // itself once; after that only the "Enter the API key" button asks.
  function keyAfter(status, sent) {
    const now = storedKey();
    if (now && now !== sent) return true; // another read got a key meanwhile
    if (status === 403) window.sessionStorage.removeItem(KEY);
    if (asked) return false;
    asked = true;
    return askForKey(status === 401 ? "This oracle needs its API key."
      : "The API key this tab holds is wrong.");
  }

  async function read(route, again = true) {
    const key = storedKey();
    const headers = key ? { "X-API-Key": key } : {};
    let response;
    try {
      response = await fetch(route, { headers, cache: "no-store" });
    } catch (error) {
      throw new RouteError("/" + route, "unreachable", error.message || String(error));
    }
    if ((response.status === 401 || response.status === 403) && again
        && keyAfter(response.status, key)) {
      return read(route, false);
    }
    let body = null;
    try { body = await response.json(); } catch (e) { body = null; }
    if (!response.ok) {
      const detail = body && body.detail !== undefined
        ? (typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail))
        : response.statusText;
      throw new RouteError("/" + route, response.status, detail);
    }
    return body;
  }

  // ------------------------------------------------------------------ helpers

  const $ = (id) => document.getElementById(id);
  const int = (n) => (n === null || n === undefined ? "unlimited" : String(n));
  const usd = (x) => (x === null || x === undefined ? "unlimited" : "$" + x.toFixed(4));
  const clock = (t) => new Date(t * 1000).toLocaleTimeString([], { hour12: false });
  const sum = (values) => values.reduce((a, b) => a + b, 0);

  function figure(name, value) {
    for (const el of document.querySelectorAll(`[data-figure="${name}"]`)) {
      el.textContent = value;
    }
  }

  function bar(id, part, whole) {
    const fraction = whole ? Math.min(1, part / whole) : 0;
    $(id).style.width = `${(100 * fraction).toFixed(1)}%`;
    $(id).classList.toggle("full", whole !== null && whole !== undefined && part >= whole);
  }

  function cell(row, text, title) {
    const td = document.createElement("td");
    td.textContent = text;
    if (title) td.title = title;
    row.appendChild(td);
    return td;
  }

  // The change per second (or per minute with scale 60) of value(read) over the last WINDOW
  // seconds of reads that keep(read) takes; null with fewer than two.
  function rate(value, keep, scale = 1) {
    const now = reads.length ? reads[reads.length - 1].t : 0;
    const taken = reads.filter((r) => keep(r) && value(r) !== undefined && now - r.t <= WINDOW);
    if (taken.length < 2) return null;
    const first = taken[0];
    const last = taken[taken.length - 1];
    const change = value(last) - value(first);
    return change < 0 ? null : (scale * change) / Math.max(1e-9, last.t - first.t);
  }

  function windowText() {
    if (reads.length < 2) return "(from the second read)";
    const span = Math.min(WINDOW, reads[reads.length - 1].t - reads[0].t);
    return span >= WINDOW - 1 ? "(last 5 min)" : `(last ${Math.round(span)} s)`;
  }

  // ------------------------------------------------------------------ charts

  function el(name, attrs, parent) {
    const node = document.createElementNS(SVG, name);
    for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
    if (parent) parent.appendChild(node);
    return node;
  }

  function roundUp(x) {
    if (x <= 0) return 1;
    const step = 10 ** Math.floor(Math.log10(x));
    return [1, 2, 5, 10].map((m) => m * step).find((m) => m >= x);
  }

  // Lines of [t, value] points over time; series: [{name, points, dashed}].
  function chart(svg, legend, series, unit) {
    // Drawn at the size it is shown (CSS pixels), so that its text keeps its size.
    const W = Math.max(320, Math.round(svg.getBoundingClientRect().width) || 560);
    const H = 150; const L = 46; const R = 10; const T = 8; const B = 20;
    svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
    svg.setAttribute("height", String(H));
    svg.replaceChildren();
    legend.replaceChildren();
    const points = series.flatMap((s) => s.points);
    if (points.length < 2) {
      el("text", { x: W / 2, y: H / 2, "text-anchor": "middle", class: "note" }, svg)
        .textContent = "the chart starts with the second read";
      return;
    }
    const t0 = Math.min(...points.map((p) => p[0]));
    const t1 = Math.max(...points.map((p) => p[0]));
    const top = roundUp(Math.max(...points.map((p) => p[1])));
    const x = (t) => L + ((t - t0) / Math.max(1e-9, t1 - t0)) * (W - L - R);
    const y = (v) => T + (1 - v / top) * (H - T - B);
    for (const v of [0, top / 2, top]) {
      el("line", { x1: L, x2: W - R, y1: y(v), y2: y(v), class: "grid" }, svg);
      el("text", { x: L - 4, y: y(v) + 4, "text-anchor": "end", class: "tick" }, svg)
        .textContent = `${Number(v.toPrecision(3))}`;
    }
    el("text", { x: L, y: H - 4, class: "tick" }, svg).textContent = clock(t0);
    el("text", { x: W - R, y: H - 4, "text-anchor": "end", class: "tick" }, svg)
      .textContent = clock(t1);
    for (const s of series) {
      if (!s.points.length) continue;
      const line = el("polyline", {
        points: s.points.map(([t, v]) => `${x(t).toFixed(1)},${y(v).toFixed(1)}`).join(" "),
        fill: "none", stroke: COLORS[s.name] || "#555", "stroke-width": 2,
      }, svg);
      if (s.dashed) line.setAttribute("stroke-dasharray", "5 3");
      const key = document.createElement("span");
      key.innerHTML = "<i></i>";
      key.firstChild.style.background = COLORS[s.name] || "#555";
      key.append(s.name);
      legend.appendChild(key);
    }
    const note = document.createElement("span");
    note.textContent = unit;
    legend.appendChild(note);
  }

  // The per-second change of value(read) between consecutive reads that keep(read) takes.
  function perSecond(value, keep) {
    const out = [];
    let previous = null;
    for (const r of reads) {
      if (!keep(r) || value(r) === undefined) continue;
      if (previous !== null && r.t > previous.t && value(r) >= value(previous)) {
        out.push([r.t, (value(r) - value(previous)) / (r.t - previous.t)]);
      }
      previous = r;
    }
    return out;
  }

  // ------------------------------------------------------------------ panels

  function showBudget(b) {
    figure("budget.calls", int(b.calls));
    figure("budget.limit_calls", int(b.limit_calls));
    figure("budget.spent_usd", usd(b.spent_usd));
    figure("budget.limit_usd", usd(b.limit_usd));
    figure("budget.remaining_calls", int(b.remaining_calls));
    figure("budget.remaining_usd", usd(b.remaining_usd));
    figure("budget.reserved_calls", int(b.reserved_calls));
    figure("budget.reserved_usd", usd(b.reserved_usd));
    figure("budget.uncertain_usd", usd(b.uncertain_usd));
    figure("budget.refused", int(b.refused));
    figure("budget.tokens.input", int(b.tokens.input));
    figure("budget.tokens.output", int(b.tokens.output));
    bar("calls-bar", b.calls, b.limit_calls);
    bar("usd-bar", b.spent_usd + b.uncertain_usd, b.limit_usd);
    const calls = rate((r) => r.calls, () => true, 60);
    const dollars = rate((r) => r.usd, () => true, 60);
    figure("rate.calls", calls === null ? "?" : calls.toFixed(1));
    figure("rate.usd", dollars === null ? "?" : usd(dollars));
    const spent = b.remaining_calls === 0 || (b.remaining_usd !== null && b.remaining_usd <= 0);
    $("budget-spent").hidden = !spent;
    const since = (r) => r.calls !== undefined;
    chart($("budget-chart"), $("budget-legend"), [
      { name: "calls", points: perSecond((r) => r.calls, since).map(([t, v]) => [t, 60 * v]) },
      { name: "refused", points: perSecond((r) => r.refused, since).map(([t, v]) => [t, 60 * v]),
        dashed: true },
    ], "(per minute)");
    return spent;
  }

  function showAnswers(s) {
    figure("answers.replica", s.replica);
    const names = [...SOURCES.filter((n) => n in s.answers),
      ...Object.keys(s.answers).filter((n) => !SOURCES.includes(n))];
    const rows = $("answers-rows");
    rows.replaceChildren();
    const same = (r) => r.replica === s.replica;
    for (const name of names) {
      const a = s.answers[name];
      const row = document.createElement("tr");
      row.dataset.source = name;
      const label = cell(row, "");
      label.innerHTML = "<i></i>";
      label.firstChild.style.background = COLORS[name] || "#555";
      label.append(name);
      cell(row, String(a.answered)).dataset.figure = `answers.${name}`;
      cell(row, String(a.fallback)).dataset.figure = `answers.${name}.fallback`;
      cell(row, String(a.deferred)).dataset.figure = `answers.${name}.deferred`;
      cell(row, a.answered ? `${((1000 * a.latency_sum_s) / a.answered).toFixed(2)} ms` : "–");
      const r = rate((x) => (x.answers[name] || 0), same);
      cell(row, r === null ? "?" : r.toFixed(1));
      rows.appendChild(row);
    }
    if (!names.length) {
      const row = document.createElement("tr");
      cell(row, "no answer yet").colSpan = 6;
      rows.appendChild(row);
    }
    const all = Object.values(s.answers);
    figure("answers.total", String(sum(all.map((a) => a.answered))));
    figure("answers.fallback", String(sum(all.map((a) => a.fallback))));
    figure("answers.deferred", String(sum(all.map((a) => a.deferred))));
    const total = rate((x) => x.total, same);
    figure("rate.answers", total === null ? "?" : total.toFixed(1));
    figure("cache.hit_ratio", `${(100 * s.cache.hit_ratio).toFixed(1)}%`);
    figure("cache.hits", String(s.cache.hits));
    figure("cache.misses", String(s.cache.misses));
    const passes = Object.entries(s.passes).flatMap(([link, why]) =>
      Object.entries(why).map(([reason, n]) => `${link} ${reason} ×${n}`));
    $("passes").textContent = passes.length ? passes.join(", ") : "never";
    const series = names.map((name) => ({
      name, points: perSecond((x) => x.answers[name] || 0, same),
    }));
    series.push({ name: "fallback", points: perSecond((x) => x.fallback, same), dashed: true });
    series.push({ name: "deferred", points: perSecond((x) => x.deferred, same), dashed: true });
    chart($("answers-chart"), $("answers-legend"), series, "(per second, this replica)");
  }

  function showQueue(b) {
    const q = b.queue;
    if (!q) throw new Error("this oracle has no asynchronous teacher queue");
    figure("queue.mode", q.mode);
    $("queue-held").hidden = !q.held_for_budget;
    for (const name of ["depth", "capacity", "in_flight", "queued", "duplicates", "dropped",
      "evicted", "asked", "answered"]) {
      figure(`queue.${name}`, String(q[name]));
    }
    figure("queue.pace", q.calls_per_window === null
      ? `unpaced: ${q.calls_in_window} asks in ${q.window_s} s`
      : `${q.calls_in_window} of ${q.calls_per_window} asks per ${q.window_s} s`);
    const failed = Object.entries(q.failed);
    figure("queue.failed", String(sum(failed.map(([, n]) => n))));
    $("queue").querySelector('[data-figure="queue.failed"]').title =
      failed.map(([why, n]) => `${why}: ${n}`).join(", ");
    bar("depth-bar", q.depth, q.capacity);
    const drops = rate((r) => r.dropped, (r) => r.dropped !== undefined, 60);
    figure("rate.drops", drops === null ? "?" : drops.toFixed(1));
    const known = (r) => r.depth !== undefined;
    chart($("queue-chart"), $("queue-legend"), [
      { name: "depth", points: reads.filter(known).map((r) => [r.t, r.depth]) },
    ], "(observations waiting)");
  }

  function showJobs(j) {
    figure("jobs.running", String(j.running));
    const rows = $("jobs-rows");
    rows.replaceChildren();
    for (const job of j.jobs) {
      const row = document.createElement("tr");
      row.dataset.job = job.job_id;
      cell(row, job.job_id.slice(0, 8), job.job_id);
      const state = cell(row, job.state, job.error || "");
      state.className = `state ${job.state}`;
      state.dataset.figure = `job.${job.job_id}.state`;
      cell(row, `${job.backend || "the chain"} (${job.mode})`);
      const progress = cell(row, "");
      const meter = document.createElement("span");
      meter.className = "meter small";
      meter.innerHTML = "<span></span>";
      meter.firstChild.style.width = `${job.total ? (100 * (job.done + job.failed)) / job.total : 100}%`;
      const text = document.createElement("span");
      text.dataset.figure = `job.${job.job_id}.done`;
      text.textContent = `${job.done} / ${job.total}`;
      progress.append(meter, text);
      cell(row, String(job.failed)).dataset.figure = `job.${job.job_id}.failed`;
      cell(row, clock(job.created), job.finished ? `finished ${clock(job.finished)}` : "");
      rows.appendChild(row);
    }
    if (!j.jobs.length) {
      const row = document.createElement("tr");
      cell(row, "no label job yet (POST /label)").colSpan = 6;
      rows.appendChild(row);
    }
  }

  function showSurrogate(backend, s) {
    figure("backend.chain", backend.chain.join(" → "));
    figure("backend.mode", backend.mode);
    figure("backend.threshold", String(backend.surrogate_min_confidence));
    figure("swaps.replica", s.replica);
    figure("swaps.serving", s.serving || "none");
    const link = backend.links.surrogate;
    $("surrogate-detail").textContent = link ? link.detail : "";
    const rows = $("swaps-rows");
    rows.replaceChildren();
    s.swaps.forEach((swap, i) => {
      const row = document.createElement("tr");
      row.dataset.swap = String(i);
      cell(row, clock(swap.at));
      cell(row, swap.model_id).dataset.figure = `swap.${i}.model_id`;
      cell(row, swap.file);
      const scores = Object.entries(swap.scores).map(([k, v]) => `${k} ${v.toFixed(3)}`);
      cell(row, scores.join(", ") || "none in the file").dataset.figure = `swap.${i}.scores`;
      cell(row, swap.recommended_min_confidence === null ? "–"
        : String(swap.recommended_min_confidence)).dataset.figure = `swap.${i}.threshold`;
      cell(row, swap.train_rows === null ? "–" : String(swap.train_rows));
      rows.appendChild(row);
    });
    if (!s.swaps.length) {
      const row = document.createElement("tr");
      cell(row, "no model served since this replica started").colSpan = 6;
      rows.appendChild(row);
    }
  }

  // Draw a panel from its figures, or say why not and keep the last ones shown.
  function panel(id, error, draw, now) {
    const section = $(id);
    const problem = section.querySelector(".problem");
    if (!error) {
      try {
        const result = draw();
        section.dataset.state = "ok";
        problem.hidden = true;
        lastShown[id] = now;
        return result;
      } catch (drawError) {
        error = drawError;
      }
    }
    section.dataset.state = "error";
    const since = lastShown[id] ? `; the figures below are those of ${clock(lastShown[id])}` : "";
    problem.textContent = `${error.message}${since}`;
    problem.hidden = false;
    return undefined;
  }

  function remember(now, got) {
    const r = { t: now };
    if (got.stats) {
      const all = Object.values(got.stats.answers);
      r.replica = got.stats.replica;
      r.answers = Object.fromEntries(Object.entries(got.stats.answers)
        .map(([name, a]) => [name, a.answered]));
      r.total = sum(all.map((a) => a.answered));
      r.fallback = sum(all.map((a) => a.fallback));
      r.deferred = sum(all.map((a) => a.deferred));
    }
    if (got.budget) {
      r.calls = got.budget.calls;
      r.usd = got.budget.spent_usd;
      r.refused = got.budget.refused;
      if (got.budget.queue) {
        r.depth = got.budget.queue.depth;
        r.dropped = got.budget.queue.dropped;
      }
    }
    reads.push(r);
    while (reads.length && now - reads[0].t > KEEP) reads.shift();
  }

  // The oracle's samples of its counters (GET /stats/history) as reads of this page, on the
  // page's clock: the server's is turned into it with /stats's `now` when the same replica
  // answered both in this poll.
  function rememberHistory(h, stats, now) {
    const offset = stats && stats.replica === h.replica ? stats.now - now : 0;
    for (const s of h.samples) {
      const r = {
        t: s.t - offset, replica: h.replica, answers: { ...s.answers },
        total: sum(Object.values(s.answers)), fallback: s.fallback, deferred: s.deferred,
        depth: s.queue_depth, dropped: s.queue_dropped, sampled: true,
      };
      if (s.llm_calls !== null) {
        r.calls = s.llm_calls;
        r.usd = s.spent_usd;
        r.refused = s.refused;
      }
      if (r.t < now && now - r.t <= KEEP) reads.push(r);
    }
    reads.sort((a, b) => a.t - b.t);
    document.body.dataset.history = String(h.samples.length);
    document.body.dataset.since = reads.length ? String(reads[0].t) : "";
  }

  function header(got, errors, routes, now, spent) {
    if (got.stats) {
      figure("version", got.stats.version);
      figure("replica", got.stats.replica);
      const url = got.stats.tensorboard_url;
      $("tensorboard").hidden = !url;
      $("no-tensorboard").hidden = Boolean(url);
      if (url) $("tensorboard").href = url;
    }
    const failed = Object.values(errors);
    const needKey = failed.some((e) => e.status === 401 || e.status === 403);
    $("key-button").hidden = !needKey;
    const banner = $("banner");
    const says = [];
    const none = routes > 0 && failed.length === routes;
    if (none) {
      const when = lastAnswer ? `; the figures below are those of ${clock(lastAnswer)}` : "";
      says.push(failed.every((e) => e.status === "unreachable")
        ? `The oracle does not answer${when}.` : `No route answered (${failed[0].message})${when}.`);
    }
    if (needKey) says.push("The oracle needs its API key: enter it with the button above.");
    if (spent) says.push("The LLM budget is spent: the LLM links pass (PUT /budget raises it).");
    banner.textContent = says.join(" ");
    banner.hidden = !says.length;
    banner.className = failed.length || needKey ? "bad" : "warn";
    $("updated").textContent = none ? `last read ${clock(now)}: nothing answered`
      : `read ${clock(now)}`;
    for (const span of document.querySelectorAll(".window")) span.textContent = windowText();
  }

  async function poll() {
    const start = Date.now() / 1000;
    const names = Object.keys(ROUTES).filter(
      (n) => !(n in readAt) || start - readAt[n] >= (SLOWEST[n] || 0) - 0.05);
    for (const n of names) readAt[n] = start;
    const past = history === "wanted" ? read("stats/history") : Promise.resolve(null);
    const [settled, sampled] = await Promise.all([
      Promise.allSettled(names.map((n) => read(ROUTES[n]))), Promise.allSettled([past]),
    ]);
    const now = Date.now() / 1000;
    const got = {};
    const errors = {};
    names.forEach((name, i) => {
      if (settled[i].status === "fulfilled") got[name] = settled[i].value;
      else errors[name] = settled[i].reason;
    });
    if (Object.keys(got).length) lastAnswer = now;
    if (history === "wanted" && sampled[0].status === "fulfilled") {
      rememberHistory(sampled[0].value, got.stats, now);
      history = "read";
    } else if (history === "wanted" && sampled[0].reason.status === 404) {
      history = "absent"; // an oracle from before /stats/history: the reads alone
    }
    if (got.stats || got.budget) remember(now, got);
    const spent = panel("budget", errors.budget, () => showBudget(got.budget), now);
    panel("answers", errors.stats, () => showAnswers(got.stats), now);
    panel("queue", errors.budget, () => showQueue(got.budget), now);
    if (names.includes("jobs")) panel("jobs", errors.jobs, () => showJobs(got.jobs), now);
    panel("surrogate", errors.backend || errors.swaps,
      () => showSurrogate(got.backend, got.swaps), now);
    header(got, errors, names.length, now, Boolean(spent));
    polls += 1;
    document.body.dataset.polls = String(polls);
    window.setTimeout(poll, EVERY * 1000);
  }

  document.addEventListener("DOMContentLoaded", () => {
    $("every").textContent = String(EVERY);
    // The next read sends the key given here.
    $("key-button").addEventListener("click", () => askForKey("Enter the oracle's API key."));
    poll();
  });
})();
