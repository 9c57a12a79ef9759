// boresight view — the workbench page.  Plain JS, no build step; the vendored Leaflet.
// Every number shown comes from the server (the library's own jobs); this file only draws and asks.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const stats = { click_ms: [], step_ms: [], seek_ms: [] };
  window.boresightStats = stats;
  let meta = null, frame = 0, mode = "locate", pendingGcp = null, lastCal = null;
  let registered = null;  // the last "register this frame": {frame, gcps: [{u, v, pred_u, pred_v, before, after, …}]}
  const picks = [];    // {id, frame, u, v, result, layer}
  const gcps = [];     // {gcp_id, frame, u, v, lat, lon, h, h_msl, before, after}
  let pickSeq = 0, gcpSeq = 0;

  function say(text, bad) {
    const m = $("message");
    m.textContent = text || "";
    m.className = bad ? "bad" : "";
  }

  // the token for requests that change something: in a header, never only the cookie (which every server on
  // this host receives); kept for this tab when the URL that carried it is gone
  const token = new URLSearchParams(location.search).get("token") || sessionStorage.getItem("boresight-token") || "";
  if (token) sessionStorage.setItem("boresight-token", token);

  async function api(path, body) {
    const opts = body === undefined ? {} : {
      method: "POST", headers: { "Content-Type": "application/json", "X-Boresight-Token": token },
      body: JSON.stringify(body),
    };
    const r = await fetch(path, Object.assign({ credentials: "same-origin" }, opts));
    if (!r.ok) {
      let msg = r.status + " " + r.statusText;
      try { msg = (await r.json()).error || msg; } catch (e) { /* not JSON */ }
      throw new Error(msg);
    }
    return r;
  }
  const json = async (path, body) => (await api(path, body)).json();

  function fmt(x, d) { return x === null || x === undefined ? "—" : Number(x).toFixed(d); }

  // ---- map -------------------------------------------------------------------------------------------
  const map = L.map("map", { preferCanvas: false, zoomSnap: 0.25 });
  const layers = {
    track: L.polyline([], { color: "#1f5fbf", weight: 2 }).addTo(map),
    footprint: L.polygon([], { color: "#e07b00", weight: 2, fill: false }).addTo(map),
    klvFootprint: L.polygon([], { color: "#7a3db8", weight: 1, dashArray: "4 4", fill: false }).addTo(map),
    centre: L.circleMarker([0, 0], { radius: 5, color: "#e07b00" }),
    klvCentre: L.circleMarker([0, 0], { radius: 4, color: "#7a3db8", dashArray: "2 2" }),
    platform: L.circleMarker([0, 0], { radius: 6, color: "#1f5fbf", fillOpacity: 0.8 }),
    vmti: L.layerGroup().addTo(map),
    picks: L.layerGroup().addTo(map),
    gcps: L.layerGroup().addTo(map),
    tracks: L.layerGroup().addTo(map),
    projected: L.layerGroup().addTo(map),
    ortho: L.layerGroup(),
  };
  L.control.layers(null, {
    "platform track": layers.track, "footprint (ours)": layers.footprint,
    "footprint (KLV)": layers.klvFootprint, "VMTI": layers.vmti, "points": layers.picks, "GCPs": layers.gcps, "tracks": layers.tracks,
    "frame on the map (ortho)": layers.ortho,
  }, { collapsed: false }).addTo(map);
  let orthoUrl = null, orthoFor = -1;
  async function drawOrtho() {
    if (!map.hasLayer(layers.ortho) || orthoFor === frame || !meta || !meta.has_pictures) return;
    const n = frame;
    orthoFor = n;
    try {
      const r = await api(`/api/frame/${n}/ortho.png`);
      const bounds = JSON.parse(r.headers.get("X-Bounds"));
      const url = URL.createObjectURL(await r.blob());
      if (n !== frame) { URL.revokeObjectURL(url); return; }
      layers.ortho.clearLayers();
      if (orthoUrl) URL.revokeObjectURL(orthoUrl);
      orthoUrl = url;
      L.imageOverlay(url, bounds, { opacity: 0.85 }).addTo(layers.ortho);
      say(`frame ${n} orthorectified on the map (hidden ground transparent)`);
    } catch (err) { orthoFor = -1; say(err.message, true); }
  }
  map.on("overlayadd", (e) => { if (e.layer === layers.ortho) { orthoFor = -1; drawOrtho(); } });
  L.control.scale({ imperial: false }).addTo(map);

  map.on("click", async (e) => {
    const lat = e.latlng.lat, lon = L.Util.wrapNum(e.latlng.lng, [-180, 180], true);
    if (mode === "gcp") {
      $("gcp-lat").value = lat.toFixed(9);
      $("gcp-lon").value = lon.toFixed(9);
      say("ground point taken from the map; add the GCP");
      return;
    }
    try {
      const p = await json("/api/project", { frame, lat, lon });
      showReadout({ target_lat_deg: lat, target_lon_deg: lon, target_h_m: p.h_m, u_px: p.u_px, v_px: p.v_px,
                    slant_range_m: p.slant_range_m, status: p.status });
      layers.projected.clearLayers();
      L.circleMarker([lat, lon], { radius: 4, color: "#000" }).addTo(layers.projected);
      drawOverlay(p.u_px !== null ? { u: p.u_px, v: p.v_px, status: p.status } : null);
      say(p.status === "ok" ? "map point → frame pixel" : "map point: " + p.status);
    } catch (err) { say(err.message, true); }
  });

  // ---- frame -----------------------------------------------------------------------------------------
  const img = $("frame"), overlay = $("overlay");
  let projectedMark = null;

  function pixelOf(ev) {
    // the frame's box spans the image's outer edges: u = −0.5 … W − 0.5 (pixel centres at integers)
    const r = img.getBoundingClientRect();
    return {
      u: ((ev.clientX - r.left) / r.width) * meta.width - 0.5,
      v: ((ev.clientY - r.top) / r.height) * meta.height - 0.5,
    };
  }

  function drawOverlay(mark) {
    if (mark !== undefined) projectedMark = mark;
    const r = img.getBoundingClientRect();
    overlay.width = Math.max(1, Math.round(r.width));
    overlay.height = Math.max(1, Math.round(r.height));
    const g = overlay.getContext("2d");
    g.clearRect(0, 0, overlay.width, overlay.height);
    if (!meta) return;
    const sx = overlay.width / meta.width, sy = overlay.height / meta.height;
    const at = (u, v) => [(u + 0.5) * sx, (v + 0.5) * sy];
    const cross = (u, v, colour, size) => {
      const [x, y] = at(u, v);
      g.strokeStyle = colour; g.lineWidth = 2; g.beginPath();
      g.moveTo(x - size, y); g.lineTo(x + size, y); g.moveTo(x, y - size); g.lineTo(x, y + size); g.stroke();
    };
    for (const p of picks) if (p.frame === frame) cross(p.u, p.v, "#ffcc00", 7);
    for (const q of gcps) if (q.frame === frame) cross(q.u, q.v, "#00e0ff", 7);
    if (registered && registered.frame === frame) {  // each pseudo-GCP, its residual before (red) ×10
      for (const q of registered.gcps) {
        const [x, y] = at(q.u, q.v);
        g.strokeStyle = "#39ff7a"; g.lineWidth = 1; g.beginPath(); g.arc(x, y, 4, 0, 2 * Math.PI); g.stroke();
        if (q.before && q.before[0] !== null) {
          g.strokeStyle = "#ff3b3b"; g.beginPath(); g.moveTo(x, y);
          g.lineTo(x - 10 * q.before[0] * sx, y - 10 * q.before[1] * sy); g.stroke();
        }
      }
    }
    if (pendingGcp && pendingGcp.frame === frame) cross(pendingGcp.u, pendingGcp.v, "#00e0ff", 10);
    if (projectedMark) {
      cross(projectedMark.u, projectedMark.v, projectedMark.status === "ok" ? "#ff3b3b" : "#999", 9);
      const [x, y] = at(projectedMark.u, projectedMark.v);  // where the marker is drawn, CSS px in the box
      overlay.dataset.markX = String(x * r.width / overlay.width);
      overlay.dataset.markY = String(y * r.height / overlay.height);
    } else {
      delete overlay.dataset.markX; delete overlay.dataset.markY;
    }
    for (const t of currentVmti) if (t.u !== null) {
      const [x, y] = at(t.u, t.v); g.strokeStyle = "#39ff7a"; g.lineWidth = 1; g.strokeRect(x - 6, y - 6, 12, 12);
    }
  }
  window.addEventListener("resize", () => drawOverlay());
  img.addEventListener("load", () => drawOverlay());

  img.addEventListener("click", async (ev) => {
    if (!meta) return;
    const t0 = performance.now();
    const { u, v } = pixelOf(ev);
    if (mode === "gcp") {
      pendingGcp = { frame, u, v };
      $("gcp-pixel").textContent = `frame ${frame} (${u.toFixed(2)}, ${v.toFixed(2)})`;
      $("gcp-id").value = $("gcp-id").value || "G" + (gcpSeq + 1);
      drawOverlay();
      say("pixel taken; give the ground point (type it or click the map) and add the GCP");
      return;
    }
    try {
      const res = await json("/api/locate", { frame, u, v });
      addPick(frame, u, v, res);
      stats.click_ms.push(performance.now() - t0);
    } catch (err) { say(err.message, true); }
  });

  function showReadout(r) {
    // each cell shows a rounded value; its data-value holds the number as the server sent it
    const cell = (id, x, d, unit) => {
      const el = $(id), none = x === null || x === undefined;
      el.textContent = none ? "—" : typeof x === "string" ? x : Number(x).toFixed(d) + (unit || "");
      el.dataset.value = none ? "" : String(x);
    };
    cell("r-lat", r.target_lat_deg, 9);
    cell("r-lon", r.target_lon_deg, 9);
    cell("r-u", r.u_px, 3);
    cell("r-v", r.v_px, 3);
    cell("r-h", r.target_h_m, 3, " m");
    cell("r-hmsl", r.target_h_msl_m, 3, " m");
    cell("r-mgrs", r.mgrs);
    cell("r-range", r.slant_range_m, 1, " m");
    const ce = r.ce90_m === undefined || r.ce90_m === null ? null
      : `${fmt(r.ce90_m, 2)} / ${fmt(r.le90_m, 2)} m` + (r.warning ? " (σ_h = 0: no height error)" : "");
    cell("r-ce", ce);
    cell("r-status", r.status || "");
  }

  function addPick(f, u, v, res) {
    const id = ++pickSeq;
    const p = { id, frame: f, u, v, result: res, ticked: false, layer: L.layerGroup().addTo(layers.picks) };
    if (res.status === "ok") {
      L.circleMarker([res.target_lat_deg, res.map_lon_deg], { radius: 4, color: "#d10", fillOpacity: 1 })
        .bindTooltip(`#${id}`).addTo(p.layer);
      if (res.ellipse90) L.polygon(res.ellipse90, { color: "#d10", weight: 1, fillOpacity: 0.15 }).addTo(p.layer);
    }
    picks.push(p);
    showReadout(res);
    drawOverlay();
    renderPicks();
    const note = res.warning ? ` — warning: ${res.warning}` : "";
    const why = res.reason ? ` — ${res.reason}` : "";
    say(res.status === "ok" ? `point #${id} located${note}` : `point #${id}: ${res.status}${why}`, res.status !== "ok");
  }

  function renderPicks() {
    const body = $("points").querySelector("tbody");
    body.replaceChildren();
    for (const p of picks) {
      const tr = document.createElement("tr");
      const tick = document.createElement("input");
      tick.type = "checkbox"; tick.checked = p.ticked; tick.dataset.testid = "tick-" + p.id;
      tick.addEventListener("change", () => { p.ticked = tick.checked; });
      const del = document.createElement("button"); del.textContent = "×";
      del.addEventListener("click", () => { layers.picks.removeLayer(p.layer); picks.splice(picks.indexOf(p), 1); renderPicks(); drawOverlay(); });
      const cells = [p.id, p.frame, fmt(p.u, 2), fmt(p.v, 2), fmt(p.result.target_lat_deg, 7),
        fmt(p.result.target_lon_deg, 7), fmt(p.result.ce90_m, 1), p.result.status];
      const c0 = document.createElement("td"); c0.appendChild(tick); tr.appendChild(c0);
      for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.appendChild(td); }
      const cz = document.createElement("td"); cz.appendChild(del); tr.appendChild(cz);
      tr.addEventListener("dblclick", () => setFrame(p.frame));
      body.appendChild(tr);
    }
  }

  const pickBody = (p) => ({ frame: p.frame, u: p.u, v: p.v, id: String(p.id) });

  $("distance").addEventListener("click", async () => {
    const t = picks.filter((p) => p.ticked);
    const two = t.length === 2 ? t : picks.slice(-2);
    if (two.length !== 2) { say("tick two points (or locate two)", true); return; }
    try {
      const d = await json("/api/distance", { points: two.map(pickBody) });
      $("measure").textContent = `#${two[0].id} → #${two[1].id}: ${d.distance_m.toFixed(2)} m ± ${fmt(d.distance_sigma_m, 2)} m (1σ) on the ellipsoid, ` +
        `${d.distance_3d_m.toFixed(2)} m ± ${fmt(d.distance_3d_sigma_m, 2)} m in 3-D, azimuth ${d.azimuth_deg.toFixed(2)}°`;
    } catch (err) { say(err.message, true); }
  });

  $("triangulate").addEventListener("click", async () => {
    const t = picks.filter((p) => p.ticked);
    if (t.length < 2) { say("tick two or more looks of one target (in different frames)", true); return; }
    try {
      const r = await json("/api/triangulate", { looks: t.map(pickBody) });
      $("measure").textContent = `triangulated from ${r.n_looks} looks: ${fmt(r.target_lat_deg, 9)}, ${fmt(r.target_lon_deg, 9)}, h ${fmt(r.target_h_m, 2)} m; ` +
        `CE90 ${fmt(r.ce90_m, 2)} m, LE90 ${fmt(r.le90_m, 2)} m, angle ${fmt(r.intersection_angle_deg, 2)}°, ${r.status}`;
      if (r.status === "ok") L.circleMarker([r.target_lat_deg, r.target_lon_deg], { radius: 6, color: "#000", fillColor: "#ff0", fillOpacity: 1 }).addTo(layers.picks);
    } catch (err) { say(err.message, true); }
  });

  async function download(path, body, name) {
    try {
      const blob = await (await api(path, body)).blob();
      const a = document.createElement("a");
      a.href = URL.createObjectURL(blob); a.download = name; document.body.appendChild(a); a.click(); a.remove();
      setTimeout(() => URL.revokeObjectURL(a.href), 5000);
    } catch (err) { say(err.message, true); }
  }
  for (const b of document.querySelectorAll("[data-export]")) {
    b.dataset.testid = "export-" + b.dataset.export;
    b.addEventListener("click", () => {
      if (!picks.length) { say("no points to export", true); return; }
      download("/api/export/" + b.dataset.export, { points: picks.map(pickBody) }, "boresight-points." + b.dataset.export);
    });
  }
  $("clear-points").addEventListener("click", () => { picks.length = 0; layers.picks.clearLayers(); renderPicks(); drawOverlay(); });

  // ---- GCPs ------------------------------------------------------------------------------------------
  $("gcp-add").addEventListener("click", () => {
    if (!pendingGcp) { say("GCP mode: click the frame first", true); return; }
    const lat = parseFloat($("gcp-lat").value), lon = parseFloat($("gcp-lon").value);
    const hText = $("gcp-h").value.trim();
    if (!isFinite(lat) || !isFinite(lon)) { say("give the GCP's lat and lon in degrees", true); return; }
    const g = Object.assign({}, pendingGcp, { gcp_id: $("gcp-id").value || "G" + (gcpSeq + 1), lat, lon });
    if (hText !== "") {
      const h = parseFloat(hText);
      if (!isFinite(h)) { say("h: expected metres", true); return; }
      if ($("gcp-datum").value === "msl") g.h_msl = h; else g.h = h;
    }
    gcpSeq++;
    gcps.push(g);
    L.circleMarker([lat, lon], { radius: 5, color: "#00a0c0" }).bindTooltip(g.gcp_id).addTo(layers.gcps);
    pendingGcp = null; $("gcp-pixel").textContent = "—";
    for (const id of ["gcp-id", "gcp-lat", "gcp-lon", "gcp-h"]) $(id).value = "";  // the form ready for the next
    renderGcps(); drawOverlay();
    say(`GCP ${g.gcp_id} added (${gcps.length})`);
  });

  function renderGcps() {
    const body = $("gcps").querySelector("tbody");
    body.replaceChildren();
    gcps.forEach((g, k) => {
      const tr = document.createElement("tr");
      const norm = (r) => (r ? Math.hypot(r[0], r[1]).toFixed(3) : "");
      const cells = [g.gcp_id, g.frame, fmt(g.u, 2), fmt(g.v, 2), fmt(g.lat, 7), fmt(g.lon, 7),
        g.h !== undefined ? fmt(g.h, 2) : g.h_msl !== undefined ? fmt(g.h_msl, 2) + " MSL" : "DEM",
        norm(g.before), norm(g.after)];
      for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.appendChild(td); }
      const del = document.createElement("button"); del.textContent = "×";
      del.addEventListener("click", () => { gcps.splice(k, 1); renderGcps(); drawOverlay(); });
      const cz = document.createElement("td"); cz.appendChild(del); tr.appendChild(cz);
      body.appendChild(tr);
    });
  }

  const gcpBody = () => gcps.map((g) => {
    const o = { frame: g.frame, u: g.u, v: g.v, lat: g.lat, lon: g.lon, gcp_id: g.gcp_id };
    if (g.h !== undefined) o.h = g.h;
    if (g.h_msl !== undefined) o.h_msl = g.h_msl;
    // a pseudo-GCP's own σ and its frame (register this frame): calibrate weights with them
    for (const k of ["sigma_px", "gcp_sigma_horizontal_m", "gcp_sigma_vertical_m", "pose_group"]) if (g[k] !== undefined) o[k] = g[k];
    return o;
  });

  $("register").addEventListener("click", async () => {
    say(`registering frame ${frame}…`);
    $("register-add").disabled = true;
    try {
      const r = await json("/api/register", { frame });
      registered = r;
      const p = $("predicted"); p.src = r.predicted_png; p.hidden = false;
      if (r.status !== "registered") {
        $("register-summary").textContent = `frame ${r.frame}: refused (${r.status}): ${r.reason}`;
        say(`frame ${r.frame} refused: ${r.status}`, true);
      } else {
        const rms = (key) => Math.sqrt(r.gcps.reduce((s, q) => s + (q[key] && q[key][0] !== null ? q[key][0] ** 2 + q[key][1] ** 2 : 0), 0) / r.gcps.length);
        const b = r.boresight ? ` — boresight of this frame alone (${r.boresight.boresight_deg.map((x) => x.toFixed(4)).join(", ")})° ± (${r.boresight.sigma_deg.map((x) => x.toFixed(4)).join(", ")})°` : "";
        $("register-summary").textContent = `frame ${r.frame}: ${r.gcps.length} pseudo-GCPs (${r.n_inliers} matches on one homography, χ² ${r.chi2_dof.toFixed(2)}); residual RMS ${rms("before").toFixed(2)} px before, ${rms("after").toFixed(2)} px after${b}`;
        $("register-add").disabled = false;
        say(`frame ${r.frame}: ${r.gcps.length} pseudo-GCPs`);
      }
      drawOverlay();
    } catch (err) { say(err.message, true); }
  });
  $("register-add").addEventListener("click", () => {
    if (!registered || !registered.gcps.length) return;
    for (const q of registered.gcps) {
      const g = { gcp_id: q.gcp_id, frame: q.frame, u: q.u, v: q.v, lat: q.lat, lon: q.lon, h: q.h,
        sigma_px: q.sigma_px, gcp_sigma_horizontal_m: q.gcp_sigma_horizontal_m,
        gcp_sigma_vertical_m: q.gcp_sigma_vertical_m, pose_group: q.pose_group };
      gcps.push(g); gcpSeq++;
      L.circleMarker([q.lat, q.lon], { radius: 3, color: "#39ff7a" }).bindTooltip(g.gcp_id).addTo(layers.gcps);
    }
    renderGcps(); drawOverlay();
    $("register-add").disabled = true;
    say(`${registered.gcps.length} pseudo-GCPs added (${gcps.length} GCPs)`);
  });

  $("calibrate").addEventListener("click", async () => {
    const free = Array.from(document.querySelectorAll("#free input:checked")).map((x) => x.value).join(",");
    if (!free) { say("choose the free parameters", true); return; }
    if (!gcps.length) { say("add GCPs first", true); return; }
    say("calibrating…");
    try {
      const r = await json("/api/calibrate", { gcps: gcpBody(), free, loss: $("loss").value });
      lastCal = r;
      r.residuals_before_px.forEach((x, k) => { gcps[k].before = x; });
      r.residuals_after_px.forEach((x, k) => { gcps[k].after = x; });
      renderGcps();
      $("cal-report").textContent = r.report;
      $("save-toml").disabled = false;
      say(`calibrated: residual RMS ${r.rms_px.toFixed(3)} px`);
    } catch (err) { say(err.message, true); }
  });
  $("save-obs").addEventListener("click", () => {
    if (!gcps.length) { say("add GCPs first", true); return; }
    download("/api/observations.csv", { gcps: gcpBody() }, "gcps.csv");
  });
  $("save-toml").addEventListener("click", () => {
    if (!lastCal) return;
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([lastCal.sensor_toml], { type: "application/toml" }));
    a.download = "calibrated.toml"; document.body.appendChild(a); a.click(); a.remove();
  });

  // ---- timeline --------------------------------------------------------------------------------------
  let currentVmti = [], loading = null;

  function setFrame(n, kind) {
    if (!meta) return;
    n = Math.max(0, Math.min(meta.n_frames - 1, n | 0));
    const t0 = performance.now();
    frame = n;
    $("scrub").value = n; $("frameno").value = n;
    projectedMark = null; layers.projected.clearLayers();
    // the read-out follows the frame on screen: the last pick of this frame, or nothing
    const here = picks.filter((p) => p.frame === n);
    if (here.length) showReadout(here[here.length - 1].result); else showReadout({});
    const token = {};
    loading = token;
    img.onload = () => {
      if (loading !== token) return;
      (kind === "seek" ? stats.seek_ms : stats.step_ms).push(performance.now() - t0);
      img.dataset.frame = String(n);
      drawOverlay();
    };
    img.src = `/api/frame/${n}.jpg`;
    const url = new URL(window.location.href);
    url.searchParams.delete("token"); url.searchParams.set("frame", n);
    history.replaceState(null, "", url);
    if (n + 1 < meta.n_frames) { const pre = new Image(); pre.src = `/api/frame/${n + 1}.jpg`; }
    frameInfo(n);
  }

  async function frameInfo(n) {
    try {
      const info = await json(`/api/frame/${n}/info`);
      if (n !== frame) return;
      $("frametime").textContent = `${info.time} (${info.frame_id})`;
      const fp = info.footprint.filter((x) => x[0] !== null);
      layers.footprint.setLatLngs(fp.length === 4 ? fp : []);
      layers.klvFootprint.setLatLngs(info.klv_footprint || []);
      if (info.centre.lat !== null) layers.centre.setLatLng([info.centre.lat, info.centre.lon]).addTo(map);
      else layers.centre.remove();
      if (info.klv_centre[0] !== null) layers.klvCentre.setLatLng(info.klv_centre).addTo(map);
      else layers.klvCentre.remove();
      if (info.platform[0] !== null) layers.platform.setLatLng([info.platform[0], info.platform[1]]).addTo(map);
      layers.vmti.clearLayers();
      currentVmti = info.vmti;
      for (const t of info.vmti) if (t.lat !== null) {
        L.circleMarker([t.lat, t.lon], { radius: 4, color: "#1a9e4a" }).bindTooltip("VMTI " + t.id).addTo(layers.vmti);
      }
      drawOverlay();
      drawOrtho();
    } catch (err) { say(err.message, true); }
  }

  $("zoom-frame").addEventListener("click", () => {
    const fp = layers.footprint.getLatLngs()[0] || [];
    if (fp.length) map.fitBounds(L.latLngBounds(fp).pad(0.4));
  });
  $("scrub").addEventListener("input", () => setFrame(+$("scrub").value, "seek"));
  $("frameno").addEventListener("change", () => setFrame(+$("frameno").value, "seek"));
  $("prev").addEventListener("click", () => setFrame(frame - 1, "step"));
  $("next").addEventListener("click", () => setFrame(frame + 1, "step"));
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT" && e.target.type !== "range") return;
    if (e.key === "ArrowRight") { e.preventDefault(); setFrame(frame + 1, "step"); }
    if (e.key === "ArrowLeft") { e.preventDefault(); setFrame(frame - 1, "step"); }
  });
  for (const r of document.querySelectorAll("input[name=mode]")) {
    r.addEventListener("change", () => { mode = r.value; say(mode === "gcp" ? "GCP mode: click the frame at a known point" : ""); });
  }

  // ---- start -----------------------------------------------------------------------------------------
  async function start() {
    try {
      meta = await json("/api/meta");
    } catch (err) { say(err.message, true); return; }
    $("source").textContent = `${meta.source} — ${meta.width}×${meta.height}, ${meta.n_frames} frames, ${meta.surface}, refraction ${meta.refraction}`;
    // what the numbers rest on, and why nothing can be located, before any click (as the command line says it)
    const banner = $("banner");
    banner.replaceChildren(...(meta.notices || []).map((t) => { const p = document.createElement("p"); p.textContent = t; return p; }));
    banner.hidden = !(meta.notices || []).length;
    $("register-panel").hidden = !meta.can_register;
    $("nframes").textContent = meta.n_frames - 1;
    $("scrub").max = meta.n_frames - 1; $("frameno").max = meta.n_frames - 1;
    for (const name of meta.parameters) {
      if (name === "time_offset" && !meta.has_trajectory) continue;
      const l = document.createElement("label");
      const c = document.createElement("input");
      c.type = "checkbox"; c.value = name; c.checked = meta.default_free.split(",").includes(name);
      c.dataset.testid = "free-" + name;
      l.appendChild(c); l.appendChild(document.createTextNode(" " + name));
      $("free").appendChild(l);
    }
    if (meta.config.tiles) L.tileLayer(meta.config.tiles, { maxZoom: 19 }).addTo(map);
    layers.track.setLatLngs(meta.track);
    if (meta.dem_bounds) {
      try {
        const hs = await json("/api/hillshade");
        if (hs.bounds) L.imageOverlay("/api/hillshade.png", hs.bounds, { opacity: 0.7 }).addTo(map).bringToBack();
      } catch (err) { /* no hillshade */ }
    }
    const b = meta.track.length ? L.latLngBounds(meta.track) : null;
    if (b && meta.looks_at) b.extend(L.latLngBounds(meta.looks_at));
    if (b) map.fitBounds(b.pad(0.15));
    else if (meta.dem_bounds) map.fitBounds(L.latLngBounds(meta.dem_bounds));
    else map.setView([0, 0], 2);
    if (meta.can_track) {  // the VMTI detections through `boresight track`: a line per track, its id at its end
      json("/api/tracks").then((r) => {
        for (const t of r.tracks) {
          L.polyline(t.points, { color: "#d62728", weight: 2 }).bindPopup(
            `track ${t.id}: ${t.n_detections} detections, ${t.speed_mps.toFixed(1)} m/s, course ${t.course_deg.toFixed(0)}°, CE90 ${t.ce90_m.toFixed(1)} m`).addTo(layers.tracks);
          const end = t.points[t.points.length - 1];
          L.circleMarker(end, { radius: 4, color: "#d62728" }).bindTooltip(t.id, { permanent: true, direction: "right", className: "track-label" }).addTo(layers.tracks);
        }
        document.body.dataset.tracks = String(r.tracks.length);
      }).catch((err) => say(err.message, true));
    }
    const asked = parseInt(new URL(window.location.href).searchParams.get("frame") || "0", 10);
    setFrame(isFinite(asked) ? asked : 0, "seek");
    document.body.dataset.ready = "1";
  }
  start();
})();
