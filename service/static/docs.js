// Starts Swagger UI on the /docs page. A file, not an inline script: the page's policy runs scripts from
// this host only. No online validator badge: it would send the document to another host.
"use strict";

(() => {
  const root = document.getElementById("swagger-ui");
  window.ui = SwaggerUIBundle({
    url: root.dataset.openapiUrl,
    domNode: root,
    deepLinking: true,
    validatorUrl: null,
  });
})();
