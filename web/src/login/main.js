// The login page: carry ?next= through the form and show a refused token.
import "./login.css";

const q = new URLSearchParams(location.search);
const next = q.get("next");
if (next && next.startsWith("/") && !next.startsWith("//")) document.getElementById("next").value = next;
if (q.has("error")) document.getElementById("login-error").hidden = false;
