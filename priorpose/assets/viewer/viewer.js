/* priorpose view: the page script (the page is written by priorpose.viz.viewer).

   The data (#viewer-data, JSON):
     kind        "eval" | "predict"
     columns     [{key, label, type: "num" | "str", digits}]: the table, in order
     sort        {key, desc}: the initial order
     failures    {label: description}: the failure filter's choices
     categories  {name: "#rrggbb"}; axis_colors: [x, y, z]
     frames      [{id, rows: [row index]}]: one per image
     rows        [{frame, image, category, status, failures: [label], <column keys>,
                   gt, pred: null | {box: [xs, ys, zs], axes: [xs, ys, zs], center},
                   points, shape: null | base64 of little-endian int16 mm (x, y, z) triples,
                   shape_source}]
   Coordinates: x right, y forward (camera depth), z up, metres.

   window.priorposeView is the page's state, for people and tests alike:
     {ready, selected (row index), frame (frame index), visible (row indices shown in the
      table, in order), sortKey, sortDesc, select(row), setFilter(category, failure)}. */
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("viewer-data").textContent);
  var rows = data.rows;
  var plot = document.getElementById("plot");
  var tbody = document.querySelector("#objects tbody");
  var thead = document.querySelector("#objects thead");
  var catSelect = document.getElementById("filter-category");
  var failSelect = document.getElementById("filter-failure");
  var WIDTH = 3, WIDTH_HIGHLIGHT = 9, DIM = 0.3;
  var SHAPE_COLOR = "#d8d8d8";
  var NULL_HIGH = {rot: true, cm: true, size: true};  // a missing error sorts as the worst
  var state = {ready: false, selected: null, frame: null, visible: [],
               sortKey: data.sort.key, sortDesc: data.sort.desc};
  window.priorposeView = state;
  var cache = {};
  var plotted = false;

  function el(tag, attrs, text) {
    var e = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) { e.setAttribute(k, attrs[k]); });
    if (text !== undefined && text !== null) e.textContent = text;
    return e;
  }

  function decode(b64) {
    if (!b64) return null;
    var bin = atob(b64), n = bin.length / 6;
    var bytes = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    var dv = new DataView(bytes.buffer), xs = [], ys = [], zs = [];
    for (var k = 0; k < n; k++) {
      xs.push(dv.getInt16(6 * k, true) / 1000);
      ys.push(dv.getInt16(6 * k + 2, true) / 1000);
      zs.push(dv.getInt16(6 * k + 4, true) / 1000);
    }
    return [xs, ys, zs];
  }

  function points(i, key) {
    var id = key + i;
    if (!(id in cache)) cache[id] = decode(rows[i][key]);
    return cache[id];
  }

  function fmt(v, col) {
    if (v === null || v === undefined || v === "") return "\u2013";
    if (col.key === "failures") return v.join(", ");
    if (col.type === "num") return Number(v).toFixed(col.digits);
    return String(v);
  }

  function describe(r) {
    var parts = [r.category, "image " + r.image, r.status.replace("_", " ")];
    if (r.rot !== undefined && r.rot !== null) parts.push("rot " + r.rot.toFixed(1) + "\u00b0");
    if (r.cm !== undefined && r.cm !== null) parts.push("trans " + r.cm.toFixed(2) + " cm");
    if (r.iou !== undefined && r.iou !== null) parts.push("IoU " + r.iou.toFixed(3));
    if (r.size !== undefined && r.size !== null) parts.push("size " + r.size.toFixed(1) + " %");
    if (r.score !== undefined && r.score !== null) parts.push("score " + r.score.toFixed(2));
    if (r.shape_source) parts.push("shape: " + r.shape_source);
    if (r.message) parts.push(r.message);
    return parts.join(" \u00b7 ");
  }

  function traces(i, selected) {
    var r = rows[i], col = data.categories[r.category] || "#999999";
    var hi = i === selected, op = (selected === null || hi) ? 1 : DIM;
    var w = hi ? WIDTH_HIGHLIGHT : WIDTH, text = describe(r), out = [];
    var axisColor = {color: [0, 0, 0, 1, 1, 1, 2, 2], cmin: 0, cmax: 2,
                     colorscale: [[0, data.axis_colors[0]], [0.5, data.axis_colors[1]],
                                  [1, data.axis_colors[2]]]};
    function lines(g, part, dash, color) {
      return {type: "scatter3d", mode: "lines", x: g[0], y: g[1], z: g[2], opacity: op,
              line: Object.assign({width: w, dash: dash}, color), hoverinfo: "text",
              text: text, meta: {row: i, part: part}, showlegend: false};
    }
    if (r.gt) {
      out.push(lines(r.gt.box, "gt_box", "dash", {color: col}));
      out.push(lines(r.gt.axes, "gt_axes", "dash", axisColor));
    }
    if (r.pred) {
      out.push(lines(r.pred.box, "pred_box", "solid", {color: col}));
      out.push(lines(r.pred.axes, "pred_axes", "solid", axisColor));
    }
    [["points", col, hi ? 3.5 : 2], ["shape", SHAPE_COLOR, hi ? 2.5 : 1.5]].forEach(function (p) {
      var xyz = points(i, p[0]);
      if (!xyz) return;
      out.push({type: "scatter3d", mode: "markers", x: xyz[0], y: xyz[1], z: xyz[2],
                opacity: op, marker: {size: p[2], color: p[1]}, hoverinfo: "text", text: text,
                meta: {row: i, part: p[0]}, showlegend: false});
    });
    return out;
  }

  function layout(frame) {
    var axis = function (title) {
      return {title: {text: title, font: {color: "#bbbbbb"}}, color: "#999999",
              gridcolor: "#2c2f38", zerolinecolor: "#444444", backgroundcolor: "#111318",
              showbackground: true};
    };
    return {paper_bgcolor: "#111318", margin: {l: 0, r: 0, t: 34, b: 0}, showlegend: false,
            uirevision: "frame-" + frame,
            title: {text: "image " + data.frames[frame].id, font: {color: "#eeeeee", size: 14}},
            scene: {aspectmode: "data", xaxis: axis("x (m)"), yaxis: axis("depth (m)"),
                    zaxis: axis("up (m)"), bgcolor: "#111318",
                    camera: {eye: {x: 0.0, y: -1.9, z: 0.9}, up: {x: 0, y: 0, z: 1}}}};
  }

  function render() {
    var frame = state.frame, sel = state.selected, all = [];
    data.frames[frame].rows.forEach(function (i) { all = all.concat(traces(i, sel)); });
    var config = {displaylogo: false, responsive: true};
    state.ready = false;
    return Plotly.react(plot, all, layout(frame), config).then(function () {
      plot.setAttribute("data-selected", String(sel));
      if (!plotted) {
        plotted = true;
        plot.on("plotly_click", function (ev) {
          var m = ev.points && ev.points.length ? ev.points[0].data.meta : null;
          if (m && m.row !== state.selected) select(m.row);
        });
      }
      state.ready = true;
    });
  }

  function showInfo(i) {
    var info = document.getElementById("info");
    info.textContent = "";
    if (i === null) { info.textContent = "no object selected"; return; }
    var r = rows[i];
    info.appendChild(el("div", {}, describe(r)));
    var f = el("div");
    r.failures.forEach(function (label) {
      f.appendChild(el("span", {"class": "fail", title: data.failures[label] || label},
                       data.failures[label] || label));
    });
    info.appendChild(f);
  }

  function select(i) {
    state.selected = i;
    state.frame = rows[i].frame;
    Array.prototype.forEach.call(tbody.rows, function (tr) {
      var on = Number(tr.getAttribute("data-row")) === i;
      tr.classList.toggle("selected", on);
      if (on) tr.scrollIntoView({block: "nearest"});
    });
    showInfo(i);
    return render();
  }
  state.select = select;

  function sortValue(r, key) {
    var v = r[key];
    if (key === "failures") return v.join(",");
    if (v === null || v === undefined) return NULL_HIGH[key] ? Infinity : -Infinity;
    return v;
  }

  function order(list) {
    var key = state.sortKey, sign = state.sortDesc ? -1 : 1;
    return list.slice().sort(function (a, b) {
      var va = sortValue(rows[a], key), vb = sortValue(rows[b], key);
      var c = (typeof va === "string") ? va.localeCompare(vb) : (va < vb ? -1 : va > vb ? 1 : 0);
      return sign * c || a - b;
    });
  }

  function passes(r) {
    var cat = catSelect.value, fail = failSelect.value;
    if (cat && r.category !== cat) return false;
    if (fail === "__any") return r.failures.length > 0;
    if (fail === "__none") return r.failures.length === 0;
    return !fail || r.failures.indexOf(fail) >= 0;
  }

  function fillTable() {
    var shown = order(rows.map(function (_, i) { return i; }).filter(function (i) {
      return passes(rows[i]);
    }));
    state.visible = shown;
    tbody.textContent = "";
    shown.forEach(function (i) {
      var tr = el("tr", {"data-row": i});
      data.columns.forEach(function (c) {
        var td = el("td", {"class": c.type === "num" ? "num" : ""});
        if (c.key === "failures") {
          rows[i].failures.forEach(function (label) {
            td.appendChild(el("span", {"class": "fail", title: data.failures[label] || label},
                              label.replace("_", " ")));
          });
        } else if (c.key === "category") {
          td.appendChild(el("span", {"class": "chip-cat",
                                     style: "background:" + data.categories[rows[i].category]}));
          td.appendChild(document.createTextNode(rows[i].category));
        } else {
          td.textContent = fmt(rows[i][c.key], c);
        }
        tr.appendChild(td);
      });
      if (i === state.selected) tr.classList.add("selected");
      tr.addEventListener("click", function () { select(i); });
      tbody.appendChild(tr);
    });
    document.getElementById("count").textContent =
      shown.length + " of " + rows.length + " objects";
    Array.prototype.forEach.call(thead.querySelectorAll("th"), function (th) {
      var on = th.getAttribute("data-key") === state.sortKey;
      th.classList.toggle("sorted", on);
      th.classList.toggle("asc", on && !state.sortDesc);
    });
  }

  function setFilter(category, failure) {
    catSelect.value = category || "";
    failSelect.value = failure || "";
    fillTable();
    if (state.visible.length && state.visible.indexOf(state.selected) < 0) {
      return select(state.visible[0]);
    }
    return Promise.resolve();
  }
  state.setFilter = setFilter;

  function build() {
    document.getElementById("title").textContent = data.title;
    var counts = {};
    rows.forEach(function (r) {
      r.failures.forEach(function (f) { counts[f] = (counts[f] || 0) + 1; });
    });
    var summary = rows.length + " objects in " + data.frames.length + " image(s)";
    if (data.iou_variant) summary += " \u00b7 3D IoU: " + data.iou_variant;
    if (data.model && data.model.name) summary += " \u00b7 model " + data.model.name;
    Object.keys(data.failures).forEach(function (f) {
      summary += " \u00b7 " + f.replace("_", " ") + ": " + (counts[f] || 0);
    });
    if (!data.has_points) summary += " \u00b7 no points (boxes only)";
    document.getElementById("summary").textContent = summary;

    var tr = el("tr");
    data.columns.forEach(function (c) {
      var th = el("th", {"data-key": c.key}, c.label);
      th.addEventListener("click", function () {
        if (state.sortKey === c.key) state.sortDesc = !state.sortDesc;
        else { state.sortKey = c.key; state.sortDesc = c.type === "num" && c.key !== "rank"; }
        fillTable();
      });
      tr.appendChild(th);
    });
    thead.appendChild(tr);

    catSelect.appendChild(el("option", {value: ""}, "all"));
    Object.keys(data.categories).forEach(function (c) {
      catSelect.appendChild(el("option", {value: c}, c));
    });
    failSelect.appendChild(el("option", {value: ""}, "all"));
    failSelect.appendChild(el("option", {value: "__any"}, "any failure"));
    Object.keys(data.failures).forEach(function (f) {
      failSelect.appendChild(el("option", {value: f, title: data.failures[f]},
                                data.failures[f].split(":")[0]));
    });
    failSelect.appendChild(el("option", {value: "__none"}, "no failure"));
    [catSelect, failSelect].forEach(function (s) {
      s.addEventListener("change", function () { setFilter(catSelect.value, failSelect.value); });
    });

    var legend = document.getElementById("legend");
    legend.appendChild(el("span", {"class": "line-solid"}));
    legend.appendChild(document.createTextNode("estimate (box; axes x y z red green blue)"));
    legend.appendChild(el("span", {"class": "line-dashed"}));
    legend.appendChild(document.createTextNode("ground truth"));
    legend.appendChild(document.createTextNode(
      " \u00b7 coloured dots: observed depth points \u00b7 small grey dots: the shape at the " +
      "estimate \u00b7"));
    Object.keys(data.categories).forEach(function (c) {
      legend.appendChild(el("span", {"class": "swatch", style: "background:" + data.categories[c]}));
      legend.appendChild(document.createTextNode(c));
    });

    fillTable();
    if (state.visible.length) select(state.visible[0]);
    else { showInfo(null); state.ready = true; }
  }

  build();
})();
