// Harness self-test: an image that uses the heap, to prove the symbol check
// catches it (linked without the wrap guard).
#include <cstdlib>

int main() {
  void* volatile p = std::malloc(16);
  std::free(p);
  return 0;
}
