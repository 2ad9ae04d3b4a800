// Harness self-test: a target image that never finishes must time out.
int main() {
  volatile unsigned spin = 0;
  for (;;) ++spin;
}
