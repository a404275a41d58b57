// Mount Foxglove Studio's App with its Foxglove WebSocket data source, an in-memory layout
// storage holding the layout served at /layout.json (id "tissue"), and an in-memory app
// configuration. The data source and layout come from the URL, as a Studio deep link:
// ?ds=foxglove-websocket&ds.url=ws://HOST:PORT&layoutId=tissue
(async () => {
  const { App, FoxgloveWebSocketDataSourceFactory, initI18n } = window;
  const data = await (await fetch("/layout.json")).json();
  const savedAt = new Date().toISOString();
  const layouts = new Map([["tissue", {
    id: "tissue", name: "tissue", permission: "CREATOR_WRITE",
    baseline: { data, savedAt }, working: undefined, syncInfo: undefined,
  }]]);
  const layoutStorage = {
    list: async () => [...layouts.values()],
    get: async (_namespace, id) => layouts.get(id),
    put: async (_namespace, layout) => { layouts.set(layout.id, layout); return layout; },
    delete: async (_namespace, id) => { layouts.delete(id); },
    importLayouts: async () => {},
    migrateUnnamespacedLayouts: async () => {},
  };
  const settings = new Map();
  const listeners = new Map();
  const appConfiguration = {
    get: (key) => settings.get(key),
    set: async (key, value) => {
      settings.set(key, value);
      for (const cb of listeners.get(key) ?? []) cb(value);
    },
    addChangeListener: (key, cb) => listeners.set(key, [...(listeners.get(key) ?? []), cb]),
    removeChangeListener: (key, cb) =>
      listeners.set(key, (listeners.get(key) ?? []).filter((c) => c !== cb)),
  };
  await initI18n();
  window.ReactDOM.render(window.React.createElement(App, {
    deepLinks: [window.location.href],
    dataSources: [new FoxgloveWebSocketDataSourceFactory()],
    appConfiguration,
    layoutStorage,
    extensionLoaders: [],
    enableGlobalCss: true,
  }), document.getElementById("root"));
})().catch((err) => { window.__mountError = String(err && err.stack || err); });
