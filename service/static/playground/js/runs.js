// The last few runs side by side: a table (task, steps, return, replay, .rrd) and their returns over the
// steps in one chart. A run is { id, label, request, frames, summary, error }.

const COLORS = ["#2f6fde", "#d9480f", "#2b8a3e", "#9c36b5", "#e67700", "#0b7285"];

export class Runs {
  constructor(table, chart, { onReplay, onDownload }, keep = 4) {
    Object.assign(this, { body: table.tBodies[0], chart, onReplay, onDownload, keep });
    this.runs = [];
    this.current = null;
    this.count = 0;
  }

  add(run) {
    run.id = ++this.count;
    run.color = COLORS[(run.id - 1) % COLORS.length];
    this.runs.unshift(run);
    this.runs.length = Math.min(this.runs.length, this.keep);
    this.current = run;
    this.render();
  }

  remove(run) {
    this.runs = this.runs.filter((r) => r !== run);
    if (this.current === run) this.current = this.runs[0] ?? null;
    this.render();
  }

  select(run) {
    this.current = run;
    this.render();
  }

  render() {
    this.body.replaceChildren(...this.runs.map((run) => this.row(run)));
    this.draw();
  }

  row(run) {
    const tr = document.createElement("tr");
    tr.className = run === this.current ? "current" : "";
    const cell = (text, className = "") => Object.assign(document.createElement("td"), { textContent: text, className });
    const swatch = Object.assign(document.createElement("span"), { className: "swatch" });
    swatch.style.background = run.color;
    const id = cell(String(run.id));
    id.prepend(swatch);
    const ret = run.summary?.return;
    const status = run.error ? "error" : run.summary ? (ret === null ? "–" : ret.toFixed(3)) : "running…";
    const actions = document.createElement("td");
    const replay = Object.assign(document.createElement("button"), { type: "button", textContent: "replay" });
    replay.disabled = !run.summary;
    replay.addEventListener("click", () => this.onReplay(run));
    const rrd = Object.assign(document.createElement("button"), { type: "button", textContent: ".rrd" });
    rrd.disabled = !run.summary;
    rrd.addEventListener("click", () => this.onDownload(run));
    actions.append(replay, " ", rrd);
    tr.append(id, cell(run.label), cell(String(run.summary?.steps ?? run.frames.length)), cell(status, "return"), actions);
    return tr;
  }

  // Cumulative reward against step, one line per run that has rewards; the current run drawn thicker.
  draw() {
    const context = this.chart.getContext("2d");
    const { width, height } = this.chart;
    context.clearRect(0, 0, width, height);
    const series = this.runs
      .filter((run) => run.frames.some((f) => f.reward !== undefined))
      .map((run) => {
        let total = 0;
        return { run, values: run.frames.map((f) => (total += f.reward ?? 0)) };
      });
    if (series.length === 0) return;
    const steps = Math.max(1, ...series.map((s) => s.values.length));
    const top = Math.max(1e-9, ...series.flatMap((s) => s.values));
    const pad = 24;
    context.strokeStyle = "#d5dbe3";
    context.strokeRect(pad, 4, width - pad - 4, height - pad - 4);
    context.fillStyle = "#5b6675";
    context.font = "11px system-ui";
    context.fillText(top.toFixed(1), 2, 14);
    context.fillText(`${steps} steps`, width - 60, height - 6);
    for (const { run, values } of series) {
      context.beginPath();
      values.forEach((v, i) => {
        const x = pad + ((width - pad - 4) * i) / Math.max(steps - 1, 1);
        const y = height - pad - ((height - pad - 8) * v) / top;
        if (i === 0) context.moveTo(x, y);
        else context.lineTo(x, y);
      });
      context.strokeStyle = run.color;
      context.lineWidth = run === this.current ? 2.5 : 1.2;
      context.stroke();
    }
  }
}
