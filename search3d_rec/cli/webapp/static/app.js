// The page's only script: asks /api/query and shows the answer. Every text the user or the scene
// supplies is inserted with textContent (never as HTML), so a question holding markup shows as text.
"use strict";

(function () {
  const body = document.body;
  const form = document.getElementById("ask-form");
  const input = document.getElementById("query");
  const status = document.getElementById("status");
  const title = document.getElementById("answer-title");
  const table = document.getElementById("hits");
  const rows = table.querySelector("tbody");
  const history = document.getElementById("history");
  const withCrops = table.querySelectorAll("th").length > 5;
  const maxChars = Number(body.dataset.maxChars || 500);

  const viewer = document.getElementById("viewer");
  if (viewer && body.dataset.grpcPort) {
    const host = location.hostname.includes(":") ? `[${location.hostname}]` : location.hostname;
    const grpc = `rerun+http://${host}:${body.dataset.grpcPort}/proxy`;
    const params = new URLSearchParams({ url: grpc });
    const renderer = new URLSearchParams(location.search).get("renderer");
    if (renderer === "webgl" || renderer === "webgpu") params.set("renderer", renderer);
    viewer.src = `/viewer/index.html?${params}`;
  }

  function cell(text) {
    const td = document.createElement("td");
    td.textContent = text;
    return td;
  }

  function show(answer) {
    title.textContent = `'${answer.query}' (${answer.target} level, ${answer.mode}, top ${answer.top})`;
    rows.replaceChildren();
    for (const hit of answer.hits) {
      const tr = document.createElement("tr");
      tr.append(cell(String(hit.rank + 1)), cell(hit.kind), cell(String(hit.id)), cell(String(hit.object_id)),
                cell(hit.score.toFixed(4)));
      if (withCrops) {
        const td = document.createElement("td");
        if (hit.crop) {
          const img = document.createElement("img");
          img.alt = `best view of ${hit.kind} ${hit.id} (frame ${hit.view_frame})`;
          img.loading = "lazy";
          img.src = hit.crop;
          img.addEventListener("error", () => img.remove());
          td.append(img);
        }
        tr.append(td);
      }
      rows.append(tr);
    }
    table.hidden = false;
    const t = answer.timings_ms;
    status.className = "";
    status.textContent = `answer ${answer.index} on the query timeline · ${t.total.toFixed(1)} ms ` +
      `(text ${t.encode.toFixed(1)}, search ${t.search.toFixed(1)}, recording ${t.record.toFixed(1)})`;
  }

  function fail(question, message) {
    status.className = "error";
    status.textContent = message;
    title.textContent = `'${question}'`;
    rows.replaceChildren();
    table.hidden = true;
  }

  function remember(question) {
    const li = document.createElement("li");
    const again = document.createElement("button");
    again.type = "button";
    again.textContent = question;
    again.addEventListener("click", () => { input.value = question; form.requestSubmit(); });
    li.append(again);
    history.prepend(li);
  }

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const question = input.value.trim();
    if (!question) return;
    if (question.length > maxChars) return fail(question.slice(0, 80) + "…", `at most ${maxChars} characters`);
    status.className = "";
    status.textContent = "asking…";
    const request = {
      query: question,
      level: document.getElementById("level").value,
      mode: document.getElementById("mode").value,
      top: Number(document.getElementById("top").value),
    };
    try {
      const response = await fetch("/api/query", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify(request),
      });
      const answer = await response.json();
      if (!response.ok) return fail(question, answer.error || `error ${response.status}`);
      show(answer);
      remember(question);
    } catch (err) {
      fail(question, `the page's server did not answer (${err})`);
    }
  });
})();
