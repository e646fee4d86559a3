// The catplan viewer page: recent jobs, submitting a problem, following a job's progress and drawing its
// plan with a time slider (issue 6). Plain JavaScript run by the browser as it is: no build step, no
// framework, nothing fetched from another host. Every URL is relative to the page, so the viewer also
// works behind a reverse proxy that serves the API under a prefix.
//
// Text that comes from the server (ids, formulas, error messages) is only ever set as textContent; the
// one piece of markup taken from the server is the plan's SVG, drawn by planner/render/, which is parsed
// as XML and imported as a DOM tree.
//
// The time slider reads only the hooks that planner/render/contract.py states (a test checks this script
// names each of them): `g.map`; `path.trajectory[data-agent]` with `data-points` ("x,y x,y ...", one point
// per run of equal nodes, stays removed); `g.visit` / `text.visit-time` with data-agent, data-node and
// data-times ("0-1,4"); and `g.assist[data-node]` / `g.assist-tag[data-node]` (collaboration).
"use strict";

(() => {
  const JOBS_REFRESH_MS = 2000;
  const PLAY_STEP_MS = 800;
  const MAX_LOG = 200;
  const PLAN_STATUSES = new Set(["optimal", "feasible"]);
  const TERMINAL = new Set(["succeeded", "failed", "cancelled"]);

  const $ = (id) => document.getElementById(id);

  const state = {
    jobId: null,
    follow: null, // {close()} for the current event stream
    plan: null,
    svg: null,
    agents: [], // per agent: {id, index, colour, trajectory, points, marker}
    visits: [], // {el, times: Set<number>}
    assistRings: [], // {el, node}
    executedUntil: null, // a replan's plan: the last executed time step (plan.executed_until)
    t: 0,
    playTimer: null,
    jobsTimer: null,
    examples: new Map(),
  };

  // -- small helpers ----------------------------------------------------------------------------------

  function el(tag, attrs = {}, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs)) {
      if (value === null || value === undefined || value === false) continue;
      if (key === "class") node.className = value;
      else if (key === "text") node.textContent = value;
      else node.setAttribute(key, value === true ? "" : String(value));
    }
    for (const child of children) {
      if (child === null || child === undefined) continue;
      node.append(child instanceof Node ? child : document.createTextNode(String(child)));
    }
    return node;
  }

  function url(path) {
    return new URL(path, document.baseURI).toString();
  }

  function token() {
    return $("token").value.trim();
  }

  function authHeaders(extra = {}) {
    const headers = { ...extra };
    if (token()) headers.Authorization = `Bearer ${token()}`;
    return headers;
  }

  function fmtTime(iso) {
    if (!iso) return "";
    const date = new Date(iso);
    if (Number.isNaN(date.getTime())) return iso;
    return date.toLocaleTimeString([], { hour: "2-digit", minute: "2-digit", second: "2-digit" });
  }

  function fmtNumber(value, digits = 0) {
    if (value === null || value === undefined) return "–";
    return typeof value === "number" ? value.toFixed(digits) : String(value);
  }

  function shortId(id) {
    return id.length > 8 ? id.slice(0, 8) : id;
  }

  /** A failed request, carrying its problem+json body (RFC 9457) when the server sent one. */
  class ApiError extends Error {
    constructor(status, problem, fallback) {
      super((problem && (problem.detail || problem.title)) || fallback);
      this.status = status;
      this.problem = problem;
    }
  }

  /** fetch() relative to the page with the token; the parsed body, or an ApiError. */
  async function api(path, { method = "GET", body = null, as = "json", headers = {} } = {}) {
    let response;
    try {
      response = await fetch(url(path), { method, body, headers: authHeaders(headers), cache: "no-store" });
    } catch (err) {
      throw new ApiError(0, null, `the server did not answer (${err.message})`);
    }
    const type = response.headers.get("content-type") || "";
    if (!response.ok) {
      let problem = null;
      if (type.includes("json")) {
        try {
          problem = await response.json();
        } catch (_) {
          problem = null;
        }
      }
      if (response.status === 401) $("token-box").open = true;
      throw new ApiError(response.status, problem, `HTTP ${response.status} ${response.statusText}`);
    }
    if (as === "text") return response.text();
    return { data: await response.json(), status: response.status };
  }

  /** Show an error (an ApiError with its problem details, or any Error) readably in `box`. */
  function showProblem(box, error, context) {
    box.replaceChildren();
    box.hidden = false;
    const problem = error && error.problem;
    const heading = el("p", { class: "problem-title" });
    heading.append(el("strong", { text: (problem && problem.title) || context || "Something went wrong" }));
    if (error && error.status) heading.append(el("span", { class: "muted", text: ` (HTTP ${error.status})` }));
    box.append(heading);
    const issues = (problem && problem.errors) || [];
    const detail = (problem && problem.detail) || (error && error.message);
    // The detail sums up the issues; with the issues listed one by one it would only repeat them.
    if (detail && !issues.length) box.append(el("p", { class: "problem-detail", text: detail }));
    if (issues.length) {
      const list = el("ul", { class: "issues" });
      for (const issue of issues) {
        const item = el("li", { class: "issue" });
        const where = issue.path === "(body)" && Number.isInteger(issue.position) ? ` (at character ${issue.position})` : "";
        item.append(el("code", { class: "issue-path", text: issue.path }), " ", el("span", { text: issue.message + where }));
        if (issue.snippet) item.append(el("pre", { class: "snippet", text: issue.snippet }));
        list.append(item);
      }
      box.append(list);
    }
    if (error && error.status === 401) {
      box.append(el("p", { class: "hint", text: "Enter the server's token under “Access token” above." }));
    }
  }

  function hideProblem(box) {
    box.hidden = true;
    box.replaceChildren();
  }

  // -- examples and submitting ------------------------------------------------------------------------

  async function loadExamples() {
    const select = $("example");
    try {
      const { data } = await api("v1/examples");
      hideProblem($("submit-error"));
      state.examples.clear();
      select.replaceChildren(select.options[0]);
      for (const item of data.items) {
        state.examples.set(item.name, item);
        const label = `${item.name.replaceAll("_", " ")} — ${item.agents} agents, ${item.environment}`;
        select.append(el("option", { value: item.name, text: label }));
      }
    } catch (err) {
      showProblem($("submit-error"), err, "The examples could not be loaded");
    }
  }

  async function pickExample() {
    const name = $("example").value;
    if (!name) return;
    hideProblem($("submit-error"));
    $("submit-status").textContent = "Loading example…";
    try {
      const text = await api(`v1/examples/${encodeURIComponent(name)}`, { as: "text" });
      $("problem").value = text;
      $("submit-status").textContent = `Loaded “${name}”.`;
    } catch (err) {
      $("submit-status").textContent = "";
      showProblem($("submit-error"), err, "The example could not be loaded");
    }
  }

  async function submit(event) {
    event.preventDefault();
    const box = $("submit-error");
    hideProblem(box);
    const text = $("problem").value;
    if (!text.trim()) {
      showProblem(box, new Error("Paste a problem as JSON, or choose an example."), "Nothing to submit");
      $("problem").focus();
      return;
    }
    const button = $("submit");
    button.disabled = true;
    $("submit-status").textContent = "Submitting…";
    try {
      // The text goes to the server as it is: its problem+json answer says exactly what is wrong.
      const { data } = await api("v1/jobs", {
        method: "POST",
        body: text,
        headers: { "Content-Type": "application/json" },
      });
      $("submit-status").textContent = `Submitted job ${shortId(data.id)}.`;
      selectJob(data.id);
      refreshJobs();
    } catch (err) {
      $("submit-status").textContent = "";
      showProblem(box, err, "The problem was not accepted");
      const body = ((err.problem && err.problem.errors) || []).find((issue) => issue.path === "(body)");
      if (body && Number.isInteger(body.position)) {
        // Put the cursor where the JSON stops making sense.
        $("problem").focus();
        $("problem").setSelectionRange(body.position, body.position + 1);
      }
    } finally {
      button.disabled = false;
    }
  }

  // -- the list of recent jobs ------------------------------------------------------------------------

  function statusBadge(status) {
    return el("span", { class: "badge", "data-status": status, text: status });
  }

  function renderJobs(items) {
    const body = $("jobs-body");
    const focused = document.activeElement && document.activeElement.dataset && document.activeElement.dataset.job;
    body.replaceChildren();
    if (!items.length) {
      body.append(el("tr", { class: "empty" }, el("td", { colspan: 4, text: "No jobs yet." })));
      return;
    }
    for (const job of items) {
      const button = el("button", {
        type: "button",
        class: "link",
        "data-job": job.id,
        "aria-label": `View job ${job.id}`,
        text: shortId(job.id),
      });
      button.addEventListener("click", () => selectJob(job.id));
      const row = el(
        "tr",
        { "data-job": job.id, "aria-current": job.id === state.jobId ? "true" : null },
        el("td", {}, button),
        el("td", {}, statusBadge(job.status)),
        el("td", { class: "num", text: fmtNumber(job.objective ?? job.progress?.objective ?? null) }),
        el("td", { class: "muted", text: fmtTime(job.created_at) }),
      );
      body.append(row);
      if (job.id === focused) button.focus();
    }
  }

  async function refreshJobs() {
    clearTimeout(state.jobsTimer);
    if (!document.hidden) {
      try {
        const { data } = await api("v1/jobs?limit=15");
        renderJobs(data.items);
        hideProblem($("jobs-error"));
        $("jobs-updated").textContent = `updated ${fmtTime(new Date().toISOString())}`;
      } catch (err) {
        showProblem($("jobs-error"), err, "The jobs could not be listed");
      }
    }
    state.jobsTimer = setTimeout(refreshJobs, JOBS_REFRESH_MS);
  }

  // -- one job: status, progress, events --------------------------------------------------------------

  function setStatus(status) {
    const badge = $("job-status");
    badge.textContent = status;
    badge.dataset.status = status;
  }

  function showProgress(progress) {
    if (!progress) return;
    $("p-objective").textContent = fmtNumber(progress.objective);
    $("p-bound").textContent = fmtNumber(progress.bound, progress.bound % 1 ? 2 : 0);
    $("p-gap").textContent = progress.gap === null || progress.gap === undefined ? "–" : `${(progress.gap * 100).toFixed(1)} %`;
    $("p-elapsed").textContent = `${fmtNumber(progress.elapsed_s, 2)} s`;
    $("p-solutions").textContent = fmtNumber(progress.solutions);
  }

  function logEvent(type, data) {
    const log = $("event-log");
    const parts = Object.entries(data || {})
      .filter(([, value]) => value !== null && value !== undefined)
      .map(([key, value]) => `${key} ${typeof value === "number" && value % 1 ? value.toFixed(3) : value}`);
    log.append(el("li", { "data-type": type }, el("time", { text: fmtTime(new Date().toISOString()) }), ` ${type}: ${parts.join(", ")}`));
    while (log.children.length > MAX_LOG) log.firstElementChild.remove();
  }

  function stopFollowing() {
    if (state.follow) state.follow.close();
    state.follow = null;
  }

  /** Follow the job's Server-Sent Events: EventSource, or (with a token, which EventSource cannot send)
   * the same stream read through fetch(). */
  function follow(jobId, onEvent) {
    const path = `v1/jobs/${encodeURIComponent(jobId)}/events`;
    if (!token()) {
      const source = new EventSource(url(path));
      for (const type of ["status", "progress", "end"]) {
        source.addEventListener(type, (message) => {
          if (type === "end") source.close(); // the stream ends here: do not let EventSource reconnect
          onEvent(type, JSON.parse(message.data));
        });
      }
      source.onerror = () => {
        if (source.readyState === EventSource.CLOSED) $("job-message").textContent = "The event stream closed.";
      };
      return { close: () => source.close() };
    }
    const controller = new AbortController();
    streamEvents(path, onEvent, controller.signal);
    return { close: () => controller.abort() };
  }

  async function streamEvents(path, onEvent, signal) {
    let lastId = null;
    for (let attempt = 0; attempt < 60 && !signal.aborted; attempt += 1) {
      try {
        const headers = authHeaders(lastId ? { "Last-Event-ID": lastId } : {});
        const response = await fetch(url(path), { headers, signal, cache: "no-store" });
        if (!response.ok) {
          showProblem($("job-error"), new ApiError(response.status, null, `events: HTTP ${response.status}`));
          return;
        }
        const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
        let buffer = "";
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buffer = (buffer + value).replaceAll("\r\n", "\n");
          let cut;
          while ((cut = buffer.indexOf("\n\n")) >= 0) {
            const block = buffer.slice(0, cut);
            buffer = buffer.slice(cut + 2);
            let type = "message";
            const data = [];
            for (const line of block.split("\n")) {
              if (line.startsWith(":")) continue;
              const [field, ...rest] = line.split(":");
              const text = rest.join(":").replace(/^ /, "");
              if (field === "event") type = text;
              else if (field === "data") data.push(text);
              else if (field === "id") lastId = text;
            }
            if (!data.length) continue;
            onEvent(type, JSON.parse(data.join("\n")));
            if (type === "end") return;
          }
        }
      } catch (err) {
        if (signal.aborted) return;
      }
      await new Promise((resolve) => setTimeout(resolve, 2000));
    }
  }

  function resetJobView(jobId) {
    $("job-empty").hidden = true;
    $("job-view").hidden = false;
    $("job-title").textContent = `Job ${shortId(jobId)}`;
    $("job-title").title = jobId;
    setStatus("…");
    for (const id of ["p-objective", "p-bound", "p-gap", "p-elapsed", "p-solutions"]) $(id).textContent = "–";
    $("job-message").textContent = "";
    showWarnings([]);
    hideProblem($("job-error"));
    $("event-log").replaceChildren();
    $("plan").hidden = true;
    $("plan-svg").replaceChildren();
    $("job-lineage").hidden = true;
    $("job-parent").hidden = true;
    $("job-replans").hidden = true;
    $("replans-list").replaceChildren();
    $("executed-note").hidden = true;
    stopPlaying();
    state.plan = null;
    state.svg = null;
  }

  /** The job's validation warnings (legal but suspicious input, e.g. a label no node carries), by path. */
  function showWarnings(warnings) {
    $("job-warnings-list").replaceChildren(
      ...warnings.map((warning) => {
        const item = el("li", { class: "warning" });
        item.append(el("code", { text: warning.path }), " ", el("span", { text: warning.message }));
        return item;
      }),
    );
    $("job-warnings").hidden = !warnings.length;
  }

  /** A link that shows another job of this page (a replan's parent, or one of its replans). */
  function jobLink(jobId) {
    const link = el("a", { href: `#job=${encodeURIComponent(jobId)}`, "data-job": jobId, text: shortId(jobId) });
    link.title = jobId;
    link.addEventListener("click", (event) => {
      event.preventDefault();
      selectJob(jobId);
    });
    return link;
  }

  /** "Replan of <parent>" and "Replanned as <child>, ..." (docs/design.md §6.11). */
  async function showLineage(job) {
    const parent = $("job-parent");
    if (job.parent) {
      const link = jobLink(job.parent);
      link.id = "parent-link";
      $("parent-link").replaceWith(link);
      parent.hidden = false;
      $("job-lineage").hidden = false;
    }
    try {
      const { data } = await api(`${job.links.replans.replace(/^\//, "")}&limit=20`);
      if (state.jobId !== job.id || !data.items.length) return;
      // The separators are text between the links, not part of them (a CSS ", " was underlined with them).
      $("replans-list").replaceChildren(...data.items.flatMap((child, i) => (i ? [", ", jobLink(child.id)] : [jobLink(child.id)])));
      $("job-replans").hidden = false;
      $("job-lineage").hidden = false;
    } catch (_) {
      // the list of replans is a nicety; the job itself is shown
    }
  }

  /** The job the address names (``#job=ID``), or null. */
  function jobInAddress() {
    return new URLSearchParams(location.hash.slice(1)).get("job");
  }

  /** Show a job. The address follows: a new history entry (so Back returns to the job before), unless it
   * already names this job (a reload, a typed address, Back itself). */
  async function selectJob(jobId) {
    stopFollowing();
    state.jobId = jobId;
    if (jobInAddress() !== jobId) history.pushState(null, "", `#job=${encodeURIComponent(jobId)}`);
    for (const row of document.querySelectorAll("#jobs-body tr[data-job]")) {
      if (row.dataset.job === jobId) row.setAttribute("aria-current", "true");
      else row.removeAttribute("aria-current");
    }
    resetJobView(jobId);
    try {
      const { data: job } = await api(`v1/jobs/${encodeURIComponent(jobId)}`);
      if (state.jobId !== jobId) return;
      setStatus(job.status);
      showProgress(job.progress);
      $("job-message").textContent = job.error || "";
      showWarnings(job.warnings || []);
      showLineage(job);
    } catch (err) {
      if (state.jobId === jobId) {
        setStatus(err && err.status === 404 ? "not found" : "error"); // not "…", which reads as loading
        showProblem($("job-error"), err, "The job could not be read");
      }
      return;
    }
    if (job.status === "queued") $("job-message").textContent = "Waiting for a worker…";
    state.follow = follow(jobId, (type, data) => {
      if (state.jobId !== jobId) return;
      logEvent(type, data);
      if (type === "status") {
        setStatus(data.status);
        if (data.status === "running") $("job-message").textContent = data.cancel_requested ? "Cancelling…" : "Solving…";
        if (data.status === "queued") $("job-message").textContent = "Waiting for a worker…";
      } else if (type === "progress") {
        showProgress(data);
      } else if (type === "end") {
        setStatus(data.status);
        finished(jobId, data);
      }
    });
  }

  async function finished(jobId, end) {
    refreshJobs();
    try {
      const { data: job } = await api(`v1/jobs/${encodeURIComponent(jobId)}`);
      if (state.jobId === jobId) showProgress(job.progress);
    } catch (_) {
      // the final numbers are a nicety; the plan below is what matters
    }
    if (!PLAN_STATUSES.has(end.plan_status)) {
      const text =
        end.error || `The job ended (${end.status}) without a plan${end.plan_status ? ` (solver: ${end.plan_status})` : ""}.`;
      $("job-message").textContent = "";
      if (end.status === "failed") showProblem($("job-error"), new Error(text), "The job failed");
      else $("job-message").textContent = text;
      return;
    }
    const how = end.status === "cancelled" ? "Cancelled with the best plan found before" : "Finished";
    $("job-message").textContent = `${how}: ${end.plan_status} plan, objective ${fmtNumber(end.objective)}.`;
    await loadPlan(jobId);
  }

  // -- the plan ---------------------------------------------------------------------------------------

  async function loadPlan(jobId) {
    const base = `v1/jobs/${encodeURIComponent(jobId)}`;
    try {
      const [{ data: plan }, svgText] = await Promise.all([api(`${base}/plan`), api(`${base}/plan.svg`, { as: "text" })]);
      if (state.jobId !== jobId) return;
      renderPlan(jobId, plan, svgText);
    } catch (err) {
      if (state.jobId === jobId) showProblem($("job-error"), err, "The plan could not be loaded");
    }
  }

  /** Node coordinates of a trajectory's data-points ("x,y x,y ..."), in the map's coordinates. */
  function pathPoints(text) {
    const points = [];
    for (const pair of (text || "").split(" ")) {
      const [x, y] = pair.split(",").map(Number);
      if (pair && !Number.isNaN(x) && !Number.isNaN(y)) points.push([x, y]);
    }
    return points;
  }

  /** "0-1,4" -> {0, 1, 4} */
  function parseTimes(text) {
    const times = new Set();
    for (const part of (text || "").split(",")) {
      if (!part.trim()) continue; // "" is no time (Number("") is 0)
      const [a, b] = part.split("-").map(Number);
      if (Number.isNaN(a)) continue;
      for (let t = a; t <= (Number.isNaN(b) || b === undefined ? a : b); t += 1) times.add(t);
    }
    return times;
  }

  function setupLinks(jobId) {
    const base = `v1/jobs/${encodeURIComponent(jobId)}`;
    for (const [id, suffix] of [["link-json", "/plan"], ["link-svg", "/plan.svg"]]) {
      const link = $(id);
      link.href = url(base + suffix);
      link.target = "_blank";
      link.onclick = async (event) => {
        if (!token()) return; // a plain link; with a token, fetch with it and open what came back
        event.preventDefault();
        try {
          const response = await fetch(link.href, { headers: authHeaders() });
          const blob = await response.blob();
          window.open(URL.createObjectURL(blob), "_blank", "noopener");
        } catch (err) {
          showProblem($("job-error"), err, "The file could not be opened");
        }
      };
    }
  }

  function renderPlan(jobId, plan, svgText) {
    const parsed = new DOMParser().parseFromString(svgText, "image/svg+xml");
    if (parsed.querySelector("parsererror") || parsed.documentElement.localName !== "svg") {
      showProblem($("job-error"), new Error("the plan's SVG could not be read"), "The plan could not be drawn");
      return;
    }
    const svg = document.importNode(parsed.documentElement, true);
    const width = Number(svg.getAttribute("width"));
    svg.removeAttribute("width");
    svg.removeAttribute("height");
    if (width) svg.style.maxWidth = `${Math.round(width * 1.5)}px`; // small maps may grow, within reason
    svg.classList.add("timed");
    $("plan-svg").replaceChildren(svg);
    state.plan = plan;
    state.svg = svg;

    const ns = svg.namespaceURI;
    const map = svg.querySelector("g.map") || svg;
    const markers = document.createElementNS(ns, "g");
    markers.setAttribute("class", "now-markers");
    // Over the paths and the visits' boxes, under their time text (drawn with a halo): a dot on top hid the
    // times of the visit it sat in, which only the map shows.
    const timeText = map.querySelector("g.visit-times");
    if (timeText) timeText.before(markers);
    else map.append(markers);

    state.agents = plan.agents.map((agent, index) => {
      const path = svg.querySelector(`path.trajectory[data-agent="${CSS.escape(agent.id)}"]`);
      const colour = (path && path.getAttribute("stroke")) || "#333333";
      const width = Number(path && path.getAttribute("stroke-width")) || 2;
      // The path has one point per run of equal nodes (a stay adds no segment), so run k is point k.
      const points = pathPoints(path && path.getAttribute("data-points"));
      const runs = [];
      agent.trajectory.forEach((node, t) => {
        if (t === 0 || node !== agent.trajectory[t - 1]) runs.push(t);
      });
      const runAt = agent.trajectory.map((_, t) => runs.filter((start) => start <= t).length - 1);
      const located = points.length === runs.length;
      const marker = document.createElementNS(ns, "g");
      marker.setAttribute("class", "now-marker");
      marker.setAttribute("data-agent", agent.id);
      const radius = Math.max(5, Math.min(10, width * 2.4));
      const circle = document.createElementNS(ns, "circle");
      circle.setAttribute("r", radius);
      circle.setAttribute("fill", colour);
      const label = document.createElementNS(ns, "text");
      label.setAttribute("y", (radius * 0.38).toFixed(2));
      label.setAttribute("font-size", (radius * 1.1).toFixed(2));
      label.textContent = String(index + 1);
      const title = document.createElementNS(ns, "title");
      marker.append(title, circle, label);
      if (located) markers.append(marker);
      // A replan's late joiner or leaver is nowhere at these times: its trajectory only pads them (§9).
      const absent = parseTimes(path && path.getAttribute("data-absent"));
      const joins = agent.trajectory.findIndex((_, t) => !absent.has(t));
      return { id: agent.id, index, colour, trajectory: agent.trajectory, points, runAt, located, marker, title, absent, joins };
    });

    state.visits = [...svg.querySelectorAll("g.visit[data-times], text.visit-time[data-times]")].map((node) => ({
      el: node,
      times: parseTimes(node.getAttribute("data-times")),
    }));
    state.executedUntil = Number.isInteger(plan.executed_until) ? plan.executed_until : null;
    if (state.executedUntil !== null) markExecuted(map, ns, state.executedUntil);
    state.assistRings = [...svg.querySelectorAll("g.assist[data-node], g.assist-tag[data-node]")].map((node) => ({
      el: node,
      node: node.getAttribute("data-node"),
    }));

    const slider = $("time");
    slider.max = String(plan.horizon);
    $("time-max").textContent = `T_p = ${plan.horizon}`;
    const ticks = $("time-ticks");
    ticks.replaceChildren();
    // Each tick under the slider's thumb at its time (placed, not spread: spread out, "24" of 0..24 sat at
    // the end of a 0..25 slider), T_p always among them.
    const every = plan.horizon <= 20 ? 1 : Math.ceil(plan.horizon / 10);
    const times = [];
    for (let t = 0; t <= plan.horizon; t += every) times.push(t);
    if (times[times.length - 1] !== plan.horizon) {
      if (plan.horizon - times[times.length - 1] < every / 2) times.pop();
      times.push(plan.horizon);
    }
    for (const t of times) {
      const tick = el("span", { class: state.executedUntil !== null && t <= state.executedUntil ? "executed" : null, text: t });
      tick.style.left = `calc(0.35rem + (100% - 0.7rem) * ${plan.horizon ? t / plan.horizon : 0})`;
      ticks.append(tick);
    }

    const results = $("results-body");
    results.replaceChildren();
    for (const agent of plan.agents) {
      const info = state.agents.find((a) => a.id === agent.id);
      results.append(
        el(
          "tr",
          { "data-agent": agent.id },
          el("th", { scope: "row" }, swatch(info), agent.id),
          el("td", { class: agent.satisfied ? "ok" : "bad", text: agent.satisfied ? "✓ satisfied" : "✗ not satisfied" }),
          el("td", { class: "num", text: agent.motion_cost }),
          el("td", { class: "num", text: agent.performance }),
        ),
      );
    }
    renderTeamTasks(plan.team_tasks || []);
    setupLinks(jobId);
    $("plan").hidden = false;
    setTime(0);
  }

  /** Each team task (docs/design.md §10.4) with its result and its witness: the atoms it relies on, when,
   * where and by whom (e.g. the bridge inspection before the first crossing). */
  function renderTeamTasks(tasks) {
    $("team").hidden = tasks.length === 0;
    const list = $("team-tasks");
    list.replaceChildren();
    for (const task of tasks) {
      const witness = el("ul", { class: "witness" });
      for (const w of task.witness) {
        witness.append(
          el(
            "li",
            { "data-time": w.time, "data-node": w.node },
            `t = ${w.time}: `,
            el("code", { text: w.atom }),
            ` at ${w.node} by ${w.agents.join(", ")}`,
          ),
        );
      }
      const verdict = task.satisfied ? "✓ satisfied" : "✗ not satisfied";
      list.append(
        el(
          "li",
          { "data-task": task.id },
          el("strong", { text: task.id }),
          " ",
          el("span", { class: task.satisfied ? "ok" : "bad", text: verdict }),
          ` (${task.score > 0 ? "+" : ""}${task.score}${task.required ? ", required" : ""})`,
          witness,
        ),
      );
    }
  }

  /** A replan's executed prefix (times 0..k, fixed): dashed over each agent's path, its visits faded. */
  function markExecuted(map, ns, k) {
    const prefixes = document.createElementNS(ns, "g");
    prefixes.setAttribute("class", "executed-prefixes");
    for (const agent of state.agents) {
      if (!agent.located) continue;
      const points = agent.points.slice(0, agent.runAt[Math.min(k, agent.runAt.length - 1)] + 1);
      if (points.length < 2) continue;
      const path = document.createElementNS(ns, "path");
      path.setAttribute("class", "executed-prefix");
      path.setAttribute("data-agent", agent.id);
      path.setAttribute("d", points.map(([x, y], i) => `${i ? "L" : "M"}${x},${y}`).join(" "));
      const original = map.querySelector(`path.trajectory[data-agent="${CSS.escape(agent.id)}"]`);
      path.setAttribute("stroke-width", String(Math.max(1, Number(original && original.getAttribute("stroke-width")) || 2) / 2));
      prefixes.append(path);
    }
    map.querySelector("g.now-markers").before(prefixes);
    for (const visit of state.visits) {
      if ([...visit.times].every((t) => t <= k)) visit.el.classList.add("executed");
    }
    $("executed-until").textContent = `t = ${k}`;
    $("executed-note").hidden = false;
  }

  function swatch(agent) {
    const chip = el("span", { class: "swatch", "aria-hidden": "true", text: agent ? agent.index + 1 : "?" });
    if (agent) chip.style.backgroundColor = agent.colour;
    return chip;
  }

  /** Show where every agent is at time t and who is helping whom. */
  function setTime(t) {
    const plan = state.plan;
    if (!plan) return;
    t = Math.max(0, Math.min(plan.horizon, Math.round(t)));
    state.t = t;
    const slider = $("time");
    slider.value = String(t);
    slider.setAttribute("aria-valuetext", `t = ${t}`);
    $("time-value").textContent = `t = ${t}`;
    $("now-t").textContent = `t = ${t}`;
    $("t-prev").disabled = t === 0;
    $("t-next").disabled = t === plan.horizon;

    const rows = $("positions-body");
    rows.replaceChildren();
    for (const agent of state.agents) {
      const executed = state.executedUntil !== null && t <= state.executedUntil;
      if (agent.absent.has(t)) {
        const joined = t < agent.joins ? `joins at t = ${agent.joins}` : "departed";
        agent.marker.setAttribute("display", "none");
        rows.append(
          el(
            "tr",
            { "data-agent": agent.id, class: ["absent", executed ? "executed" : null].filter(Boolean).join(" ") },
            el("th", { scope: "row" }, swatch(agent), agent.id),
            el("td", { class: "node", text: "—" }),
            el("td", { class: "muted", text: joined + (executed ? " (executed)" : "") }),
          ),
        );
        continue;
      }
      agent.marker.removeAttribute("display");
      const node = agent.trajectory[t];
      const before = t > 0 && !agent.absent.has(t - 1) ? agent.trajectory[t - 1] : null;
      const first = t === 0 || before === null;
      const move = (first ? (t === 0 ? "start" : "joins") : before === node ? "stays" : `from ${before}`) + (executed ? " (executed)" : "");
      if (agent.located) {
        const [x, y] = agent.points[agent.runAt[t]];
        agent.marker.setAttribute("transform", `translate(${x},${y})`);
        agent.title.textContent = `${agent.id} at ${node}, t = ${t}`;
      }
      rows.append(
        el(
          "tr",
          { "data-agent": agent.id, class: executed ? "executed" : null },
          el("th", { scope: "row" }, swatch(agent), agent.id),
          el("td", { class: "node", text: node }),
          el("td", { class: "muted", text: move }),
        ),
      );
    }

    const list = $("assists-now");
    list.replaceChildren();
    const activeNodes = new Set();
    for (const agent of plan.agents) {
      for (const assist of agent.assists || []) {
        if (assist.time !== t) continue;
        const node = agent.trajectory[t];
        activeNodes.add(node);
        const helpers = assist.helpers.join(", ");
        list.append(
          el(
            "li",
            { "data-helped": agent.id, "data-helpers": assist.helpers.join(" "), "data-node": node },
            el("strong", { text: helpers || "(nobody)" }),
            ` ${assist.helpers.length > 1 ? "help" : "helps"} `,
            el("strong", { text: agent.id }),
            ` at ${node} with `,
            el("code", { text: assist.cat }),
          ),
        );
      }
    }
    if (!list.children.length) list.append(el("li", { class: "muted none", text: `Nobody at t = ${t}.` }));

    for (const item of $("team-tasks").querySelectorAll("li[data-time]")) {
      item.classList.toggle("is-now", Number(item.getAttribute("data-time")) === t);
    }
    for (const visit of state.visits) visit.el.classList.toggle("is-now", visit.times.has(t));
    for (const ring of state.assistRings) ring.el.classList.toggle("is-now", activeNodes.has(ring.node));
  }

  function stopPlaying() {
    clearInterval(state.playTimer);
    state.playTimer = null;
    const button = $("t-play");
    button.setAttribute("aria-pressed", "false");
    button.textContent = "Play";
  }

  function togglePlay() {
    if (state.playTimer) {
      stopPlaying();
      return;
    }
    if (!state.plan) return;
    if (state.t >= state.plan.horizon) setTime(0);
    const button = $("t-play");
    button.setAttribute("aria-pressed", "true");
    button.textContent = "Pause";
    state.playTimer = setInterval(() => {
      if (!state.plan || state.t >= state.plan.horizon) stopPlaying();
      else setTime(state.t + 1);
    }, PLAY_STEP_MS);
  }

  // -- start ------------------------------------------------------------------------------------------

  function start() {
    const saved = sessionStorage.getItem("catplan-token");
    if (saved) $("token").value = saved;
    let applied = token();
    const applyToken = () => {
      if (token() === applied) return; // Enter both submits the form and commits (changes) the field
      applied = token();
      if (token()) sessionStorage.setItem("catplan-token", token());
      else sessionStorage.removeItem("catplan-token");
      refreshJobs();
      if (!state.examples.size) loadExamples();
      if (state.jobId) selectJob(state.jobId);
    };
    $("token").addEventListener("change", applyToken);
    $("token-form").addEventListener("submit", (event) => {
      event.preventDefault();
      applyToken();
      $("token-box").open = false;
    });
    $("example").addEventListener("change", pickExample);
    $("submit-form").addEventListener("submit", submit);
    $("time").addEventListener("input", (event) => {
      stopPlaying();
      setTime(Number(event.target.value));
    });
    $("t-prev").addEventListener("click", () => {
      stopPlaying();
      setTime(state.t - 1);
    });
    $("t-next").addEventListener("click", () => {
      stopPlaying();
      setTime(state.t + 1);
    });
    $("t-play").addEventListener("click", togglePlay);
    document.addEventListener("visibilitychange", () => {
      if (!document.hidden) refreshJobs();
    });
    loadExamples();
    refreshJobs();
    // The address leads: a #job= typed or pasted into this tab, Back and Forward show the job it names.
    window.addEventListener("hashchange", followAddress);
    window.addEventListener("popstate", followAddress);
    followAddress();
  }

  function followAddress() {
    const wanted = jobInAddress();
    if (wanted && wanted !== state.jobId) selectJob(wanted);
    else if (!wanted && state.jobId) clearJob();
  }

  /** Back to "No job selected" (an address without a job, e.g. Back to the page as first opened). */
  function clearJob() {
    stopFollowing();
    stopPlaying();
    state.jobId = null;
    for (const row of document.querySelectorAll("#jobs-body tr[aria-current]")) row.removeAttribute("aria-current");
    $("job-view").hidden = true;
    $("job-empty").hidden = false;
  }

  start();
})();
